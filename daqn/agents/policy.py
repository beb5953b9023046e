"""Option-conditioned epsilon-greedy policy for L0.

Each option runs with its own exploration rate (the paper sets it to 1 - the option's evaluated
success rate, at least 0.01; explore options use 1.0), so epsilon is read per sample from the
``epsilon`` key written by the planner instead of being a single annealed number as in TorchRL's
``EGreedyModule``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Categorical, Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import QValueModule

from daqn.fast_paths import has_forward_hooks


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
        if epsilon.numel():
            low, high = (float(v) for v in torch.aminmax(epsilon))  # one reduction, not min() + max()
            if not (0.0 <= low and high <= 1.0):  # also rejects NaN
                raise ValueError(
                    f"OptionEpsilonGreedy: epsilon must lie in [0, 1], got values in [{low}, {high}]"
                )
        draw = torch.rand(action.shape, generator=self.generator).to(action.device)
        random_action = torch.randint(
            0, self.num_actions, action.shape, generator=self.generator, dtype=action.dtype
        ).to(action.device)
        explore = draw < epsilon.to(draw.dtype)
        tensordict.set(self.action_key, torch.where(explore, random_action, action))
        return tensordict


def _is_standard_layout(modules) -> bool:
    """True for ``(TensorDictModule(MultiHeadQNet), QValueModule, OptionEpsilonGreedy)`` as ``make_policy`` builds."""
    from daqn.agents.qnet import MultiHeadQNet

    if len(modules) != 3:
        return False
    q_module, greedy, explore = modules
    return (type(q_module) is TensorDictModule and isinstance(q_module.module, MultiHeadQNet)
            and len(q_module.in_keys) == 2 and len(q_module.out_keys) == 1
            and type(greedy) is QValueModule
            and greedy.action_space == "categorical" and len(greedy.out_keys) == 3
            and greedy.out_keys[1] == q_module.out_keys[0] and isinstance(explore, OptionEpsilonGreedy)
            and explore.action_key == greedy.out_keys[0])


class OptionGreedyPolicy(TensorDictSequential):
    """``TensorDictSequential(q_module, QValueModule, OptionEpsilonGreedy)`` with a direct acting path.

    Why: the policy runs once per env step with a batch of one, where the key bookkeeping of
    the three TensorDict modules costs more than the Q network itself. For a plain ``TensorDict``
    input (no ``tensordict_out``, categorical actions, a ``MultiHeadQNet``) the
    forward calls the network, masks it (``QValueModule``'s ``action_mask_key``, if set), takes the
    argmax and the chosen value like ``QValueModule`` and runs the epsilon-greedy step: the same
    numbers and keys. Anything else takes the ``TensorDictSequential`` path.
    """

    def _direct_path_ok(self, tensordict) -> bool:
        if type(tensordict) is not TensorDict or self.inplace not in (None, True):  # False / "empty": new outputs
            return False
        modules = tuple(self.module)
        if has_forward_hooks(self, *modules):
            return False
        key = (tuple(map(id, modules)), tuple(self.out_keys))
        cached = self.__dict__.get("_direct_layout")
        if cached is None or cached[0] != key:  # the module structure is checked once
            # after select_out_keys() the general path writes only the selected keys
            all_out = {k for m in modules for k in m.out_keys}
            cached = (key, _is_standard_layout(modules) and set(self.out_keys) == all_out)
            self.__dict__["_direct_layout"] = cached
        return cached[1]

    def forward(self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None, **kwargs):
        if tensordict_out is not None or kwargs or not self._direct_path_ok(tensordict):
            return super().forward(tensordict, tensordict_out, **kwargs)
        q_module, greedy, explore = self.module
        obs = tensordict.get(q_module.in_keys[0], None)
        option = tensordict.get(q_module.in_keys[1], None)
        if obs is None or option is None:  # let the TensorDict modules raise their usual error
            return super().forward(tensordict)
        action_value = q_module.module(obs, option)
        if greedy.action_mask_key is not None:
            mask = tensordict.get(greedy.action_mask_key, None)
            if mask is None:
                return super().forward(tensordict)
            action_value = torch.where(mask, action_value, torch.finfo(action_value.dtype).min)
        action = torch.argmax(action_value, dim=-1).to(torch.long)
        chosen = action_value.gather(-1, action.unsqueeze(-1))
        action_key, value_key, chosen_key = greedy.out_keys
        tensordict.update({action_key: action, value_key: action_value, chosen_key: chosen})
        return explore(tensordict)


def make_policy(
    q_module: TensorDictModule,
    action_spec: TensorSpec,
    epsilon_key: NestedKey = "epsilon",
    generator: torch.Generator | None = None,
    action_mask_key: NestedKey | None = None,
) -> OptionGreedyPolicy:
    """Q module -> greedy action (``QValueModule``) -> per-sample epsilon-greedy.

    Reads ``observation``, ``head``, ``epsilon`` (and ``action_mask_key``, if given: the greedy
    action is the best allowed one, daqn/envs/repeat_guard.py); writes ``action_value``,
    ``action`` (int64 index) and ``chosen_action_value``.

    Example:
        >>> from daqn.agents.qnet import GridMLP, make_q_module
        >>> policy = make_policy(make_q_module(GridMLP((6, 5, 5)), 4), Categorical(4))
    """
    greedy = QValueModule(spec=action_spec, action_value_key="action_value", action_mask_key=action_mask_key)
    explore = OptionEpsilonGreedy(action_spec, epsilon_key=epsilon_key, generator=generator)
    return OptionGreedyPolicy(q_module, greedy, explore)
