"""Option-conditioned epsilon-greedy policy."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type

from daqn.agents.policy import OptionEpsilonGreedy, make_policy
from daqn.agents.qnet import GridMLP, make_q_module

A = 4


def make(seed=0):
    torch.manual_seed(seed)
    q = make_q_module(GridMLP((6, 3, 3), hidden=(16,)), num_actions=A, capacity=4)
    q.module.ensure_heads(3)
    return make_policy(q, Categorical(A), generator=torch.Generator().manual_seed(seed))


def batch(epsilon, seed=0):
    n = len(epsilon)
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        observation=torch.randint(0, 2, (n, 6, 3, 3), generator=g, dtype=torch.uint8),
        head=torch.arange(n) % 3,
        epsilon=torch.tensor(epsilon, dtype=torch.float32),
        batch_size=[n],
    )


def test_epsilon_zero_is_greedy_on_the_selected_head():
    policy = make()
    td = policy(batch([0.0] * 64))
    assert td["action"].dtype == torch.int64 and td["action"].shape == (64,)
    assert (td["action"] == td["action_value"].argmax(-1)).all()
    # a different option gives different Q values for the same observation
    td2 = policy(batch([0.0] * 64).set("head", torch.zeros(64, dtype=torch.long)))
    assert not torch.allclose(td["action_value"], td2["action_value"])


def test_epsilon_one_is_uniform():
    policy = make()
    counts = torch.bincount(policy(batch([1.0] * 4000))["action"], minlength=A).float()
    expected = 4000 / A
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert (counts > 0).all()
    assert chi2 < 16.3, f"chi-square {chi2:.1f} (3 dof, p=0.001) for counts {counts.tolist()}"


def test_per_sample_epsilon_in_one_batch():
    policy = make()
    n = 600
    eps = [0.0, 1.0, 0.5] * (n // 3)
    td = policy(batch(eps))
    greedy = td["action"] == td["action_value"].argmax(-1)
    eps = torch.tensor(eps)
    assert greedy[eps == 0].all()
    # random actions match greedy 1/A of the time: rate 0.25 at eps 1, 0.625 at eps 0.5
    assert 0.15 < greedy[eps == 1].float().mean() < 0.35
    assert 0.5 < greedy[eps == 0.5].float().mean() < 0.75


def test_deterministic_exploration_type_disables_randomness():
    policy = make()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = policy(batch([1.0] * 64))
    assert (td["action"] == td["action_value"].argmax(-1)).all()


def test_seeded_generator_is_reproducible_and_single_env_works():
    a = make(seed=3)(batch([1.0] * 50))["action"]
    b = make(seed=3)(batch([1.0] * 50))["action"]
    assert torch.equal(a, b)
    single = make()(batch([0.0])[0])
    assert single["action"].shape == () and single["action"] == single["action_value"].argmax()


def test_bad_inputs_raise_clear_errors():
    policy = make()
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        policy(batch([0.0, 1.5]))
    td = batch([0.0, 0.0])
    del td["epsilon"]
    with pytest.raises(KeyError, match="epsilon"):
        policy(td)
    with pytest.raises(TypeError, match="Categorical"):
        OptionEpsilonGreedy(OneHot(A))
    with pytest.raises(TypeError, match="Categorical"):
        OptionEpsilonGreedy(Bounded(-1, 1, shape=(2,)))


def test_evaluation_caps_option_epsilons_but_keeps_explore_runs_random():
    from daqn.agents.skills import EvalEpsilon
    td = TensorDict({"epsilon": torch.tensor([1.0, 1.0, 0.5, 0.005]), "head": torch.tensor([0, 3, 1, 2])}, [4])
    out = EvalEpsilon(0.01)(td)["epsilon"]
    assert out.tolist() == pytest.approx([1.0, 0.01, 0.01, 0.005])
