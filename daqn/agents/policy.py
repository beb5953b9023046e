"""Option-conditioned epsilon-greedy policy for L0.

Each option runs with its own exploration rate (the paper sets it to 1 - the option's evaluated
success rate, at least 0.01; explore options use 1.0), so epsilon is read per sample from the
``epsilon`` key written by the planner instead of being a single annealed number as in TorchRL's
``EGreedyModule``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Categorical, Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import QValueModule


class OptionEpsilonGreedy(TensorDictModuleBase):
    """Replace the greedy action by a uniform random one with probability ``epsilon`` per sample.

    Like ``EGreedyModule`` it only randomises under ``ExplorationType.RANDOM`` (or unset);
    under DETERMINISTIC / MODE / MEAN the greedy action is kept.

    Args:
        action_spec: a ``Categorical`` spec (integer actions), or a Composite holding one at
            ``action_key``.
        epsilon_key: per-sample exploration rate, float in [0, 1], shape batch (or batch + [1]).
        action_key: where the greedy action is read and the chosen action written.
        generator: optional ``torch.Generator`` for reproducible draws.

    Example:
        >>> from tensordict import TensorDict
        >>> greedy = OptionEpsilonGreedy(Categorical(4), generator=torch.Generator().manual_seed(0))
        >>> td = TensorDict(action=torch.zeros(3, dtype=torch.long), epsilon=torch.tensor([0., 1., 1.]),
        ...                 batch_size=[3])
        >>> greedy(td)["action"][0].item()
        0
    """

    def __init__(
        self,
        action_spec: TensorSpec,
        epsilon_key: NestedKey = "epsilon",
        action_key: NestedKey = "action",
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        spec = action_spec[action_key] if isinstance(action_spec, Composite) else action_spec
        if not isinstance(spec, Categorical) or spec.shape != torch.Size([]):
            raise TypeError(
                f"OptionEpsilonGreedy: expected a scalar Categorical action spec (integer actions), "
                f"got {type(spec).__name__} with shape {tuple(spec.shape)}"
            )
        self.action_spec = spec
        self.num_actions = int(spec.n)
        self.epsilon_key = epsilon_key
        self.action_key = action_key
        self.generator = generator
        self.in_keys = [action_key, epsilon_key]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key, None)
        epsilon = tensordict.get(self.epsilon_key, None)
        if action is None or epsilon is None:
            missing = self.action_key if action is None else self.epsilon_key
            raise KeyError(f"OptionEpsilonGreedy: key {missing!r} not found in the input tensordict")
        if epsilon.shape != action.shape:
            if epsilon.shape == (*action.shape, 1):
                epsilon = epsilon.squeeze(-1)
            elif epsilon.numel() == 1:
                epsilon = epsilon.reshape(()).expand(action.shape)
            else:
                raise ValueError(
                    f"OptionEpsilonGreedy: epsilon shape {tuple(epsilon.shape)} does not match the "
                    f"action shape {tuple(action.shape)}"
                )
        if epsilon.numel() and (epsilon.min() < 0 or epsilon.max() > 1):
            raise ValueError(
                f"OptionEpsilonGreedy: epsilon must lie in [0, 1], got values in "
                f"[{float(epsilon.min())}, {float(epsilon.max())}]"
            )
        draw = torch.rand(action.shape, generator=self.generator).to(action.device)
        random_action = torch.randint(
            0, self.num_actions, action.shape, generator=self.generator, dtype=action.dtype
        ).to(action.device)
        explore = draw < epsilon.to(draw.dtype)
        tensordict.set(self.action_key, torch.where(explore, random_action, action))
        return tensordict


def make_policy(
    q_module: TensorDictModule,
    action_spec: TensorSpec,
    epsilon_key: NestedKey = "epsilon",
    generator: torch.Generator | None = None,
) -> TensorDictSequential:
    """Q module -> greedy action (``QValueModule``) -> per-sample epsilon-greedy.

    Reads ``observation``, ``option``, ``epsilon``; writes ``action_value``, ``action`` (int64
    index) and ``chosen_action_value``.

    Example:
        >>> from daqn.agents.qnet import GridMLP, make_q_module
        >>> policy = make_policy(make_q_module(GridMLP((6, 5, 5)), 4), Categorical(4))
    """
    greedy = QValueModule(spec=action_spec, action_value_key="action_value")
    explore = OptionEpsilonGreedy(action_spec, epsilon_key=epsilon_key, generator=generator)
    return TensorDictSequential(q_module, greedy, explore)
