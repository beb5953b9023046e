"""L0 learner: multi-head Q network, option epsilon-greedy policy, DDQN + MMC loss, update step."""
from daqn.agents.learner import DQNLearner, make_optimizer
from daqn.agents.loss import DDQNMMCLoss
from daqn.agents.policy import OptionEpsilonGreedy, make_policy
from daqn.agents.qnet import GridMLP, MultiHeadQNet, NatureCNN, make_q_module

__all__ = [
    "DDQNMMCLoss",
    "DQNLearner",
    "GridMLP",
    "MultiHeadQNet",
    "NatureCNN",
    "OptionEpsilonGreedy",
    "make_optimizer",
    "make_policy",
    "make_q_module",
]
