"""The L0 option signal (paper, "Interactions Between L1 and L0 Agents").

While an option runs from abstract state ``start`` towards ``goal``:

* ``option_reward`` = 1 iff F(s') == goal (an explore option has goal all -1: never);
* ``option_done`` = F(s') != start, or the env terminated, or a life was lost
  (terminal for L0 bootstrapping: the option's episode ended);
* ``option_truncated`` = (step cap reached or env truncated) and not ``option_done``
  (the option ends, but the value still bootstraps).
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import Transform

from daqn.fast_paths import fast_set

__all__ = ["option_signal", "signal_arrays", "OptionSignalTransform"]


def signal_arrays(xp, start, goal, nxt, ends, truncated, steps, step_cap: int):
    """The option signal, computed once for numpy arrays (``xp=numpy``: a few microseconds on CPU)
    or torch tensors (``xp=torch``: any device). ``ends``: the flags that end the option's episode
    (terminated, life lost); flags may be None (False) or shaped ``[*B]``, ``[*B, 1]`` or
    broadcastable; ``goal`` None is an explore option; ``steps`` None counts 0."""
    if start.shape != nxt.shape or (goal is not None and goal.shape != nxt.shape):
        raise ValueError(
            f"option_signal: start {tuple(start.shape)}, goal {None if goal is None else tuple(goal.shape)} "
            f"and next_abstract {tuple(nxt.shape)} must have the same shape [*B, N]"
        )
    flag_shape = tuple(nxt.shape[:-1]) + (1,)

    def flag(x):  # -> [*B, 1]
        if tuple(x.shape) != flag_shape and x.ndim == len(flag_shape) - 1:
            x = x[..., None]
        return x if tuple(x.shape) == flag_shape else xp.broadcast_to(x, flag_shape)

    done = (nxt != start).any(-1)[..., None]
    for extra in ends:
        if extra is not None:
            done = done | flag(extra)
    capped = flag((steps if steps is not None else xp.zeros_like(done[..., 0], dtype=xp.int64)) + 1 >= step_cap)
    if truncated is not None:
        capped = capped | flag(truncated)
    reached = xp.zeros_like(done) if goal is None else (nxt == goal).all(-1)[..., None]
    if xp is np:
        return torch.from_numpy(reached.astype(np.float32)), torch.from_numpy(done), torch.from_numpy(capped & ~done)
    return reached.to(torch.float32), done, capped & ~done


def option_signal(start, goal, next_abstract, terminated, truncated, option_steps, step_cap, life_lost=False):
    """Option reward/done/truncation for a batch of transitions.

    Args:
        start, goal, next_abstract: int64 ``[*B, N]`` (goal all -1 for an explore option).
        terminated, truncated: env flags, bool ``[*B, 1]`` or ``[*B]``.
        option_steps: int64 ``[*B]`` steps taken in the option *before* this one.
        step_cap: the option's step budget (``option_steps + 1 >= step_cap`` truncates).
        life_lost: bool, ``[*B]`` or ``[*B, 1]``.

    Returns:
        ``(reward float32 [*B, 1], done bool [*B, 1], truncated bool [*B, 1])``.

    Example:
        >>> s, g = torch.tensor([[0, 0]]), torch.tensor([[1, 0]])
        >>> option_signal(s, g, g, torch.tensor([[False]]), torch.tensor([[False]]), torch.tensor([3]), 500)
        (tensor([[1.]]), tensor([[True]]), tensor([[False]]))
    """
    start, goal, nxt = (torch.as_tensor(x) for x in (start, goal, next_abstract))
    if step_cap is None or int(step_cap) < 1:
        raise ValueError(f"option_signal: step_cap must be >= 1, got {step_cap!r}")
    flags = (torch.as_tensor(x, dtype=torch.bool, device=start.device) for x in (terminated, truncated, life_lost))
    terminated, truncated, life_lost = flags
    steps = torch.as_tensor(option_steps, device=start.device)
    return signal_arrays(torch, start, goal, nxt, (terminated, life_lost), truncated, steps, int(step_cap))


class OptionSignalTransform(Transform):
    """Writes ``("next", option_reward/option_done/option_truncated)`` from the planner's keys.

    Reads from the root tensordict ``option_start`` / ``option_goal`` (int64 ``[N]``) and
    ``option_steps`` (int64 ``[]``); from ``next`` the new abstract state, ``terminated``,
    ``truncated`` and, optionally, a life-loss flag. When the planner keys are absent
    (e.g. ``env.rollout`` with a random policy) the step is treated as an explore option
    started at the current abstract state. Must come after an ``AbstractStateTransform``.

    Args:
        step_cap (int, optional): option step budget. Defaults to 500.
        abstract_key (NestedKey, optional): abstract state key. Defaults to ``"abstract"``.
        life_lost_key (NestedKey, optional): a bool key in ``next`` flagging a life loss
            (e.g. ``"end-of-life"`` of TorchRL's ``EndOfLifeTransform``); treated as
            ``False`` when absent from the data. Defaults to ``None``.
        lives_key (NestedKey, optional): a lives counter present at root and in ``next``;
            a decrease counts as a life loss. Defaults to ``None``.
        reward_key, done_key, truncated_key (NestedKey, optional): output names. Default
            to ``"option_reward"``, ``"option_done"``, ``"option_truncated"``.
        start_key, goal_key, steps_key (NestedKey, optional): planner input names. Default
            to ``"option_start"``, ``"option_goal"``, ``"option_steps"``.

    Examples:
        >>> from daqn.envs.factory import make_env
        >>> env = make_env("four_rooms", step_cap=50)  # holds this transform
        >>> td = env.rollout(3)
        >>> td["next", "option_done"].shape, td["next", "option_reward"].dtype
        (torch.Size([3, 1]), torch.float32)
    """

    def __init__(self, step_cap: int = 500, abstract_key="abstract", life_lost_key=None, lives_key=None,
                 reward_key="option_reward", done_key="option_done", truncated_key="option_truncated",
                 start_key="option_start", goal_key="option_goal", steps_key="option_steps"):
        if int(step_cap) < 1:
            raise ValueError(f"OptionSignalTransform: step_cap must be >= 1, got {step_cap!r}")
        super().__init__(in_keys=[abstract_key], out_keys=[reward_key, done_key, truncated_key])
        self.step_cap = int(step_cap)
        self.abstract_key = abstract_key
        self.life_lost_key, self.lives_key = life_lost_key, lives_key
        self.reward_key, self.done_key, self.truncated_key = reward_key, done_key, truncated_key
        self.start_key, self.goal_key, self.steps_key = start_key, goal_key, steps_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        nxt = next_tensordict.get(self.abstract_key, None)
        if nxt is None:
            raise KeyError(
                f"OptionSignalTransform: {self.abstract_key!r} missing from the step output; "
                f"append an AbstractStateTransform before it."
            )
        start = tensordict.get(self.start_key, None)
        goal = steps = None
        if start is None:  # no planner: explore option started at the current abstract state
            start = tensordict.get(self.abstract_key, nxt)
        else:
            goal = tensordict.get(self.goal_key, None)
            steps = tensordict.get(self.steps_key, None)
        ends = [next_tensordict.get("terminated", None)]
        if self.life_lost_key is not None:
            ends.append(next_tensordict.get(self.life_lost_key, None))
        if self.lives_key is not None:
            before, after = tensordict.get(self.lives_key, None), next_tensordict.get(self.lives_key, None)
            if before is not None and after is not None:
                ends.append(after < before)
        truncated = next_tensordict.get("truncated", None)
        if nxt.device.type == "cpu" and start.device.type == "cpu":
            arrays = [None if v is None else v.numpy() for v in (start, goal, nxt, truncated, steps, *ends)]
            start, goal, nxt, truncated, steps, *ends = arrays
            out = signal_arrays(np, start, goal, nxt, ends, truncated, steps, self.step_cap)
        else:
            out = signal_arrays(torch, start, goal, nxt, ends, truncated, steps, self.step_cap)
        for key, value in zip((self.reward_key, self.done_key, self.truncated_key), out):
            fast_set(next_tensordict, key, value)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = tensordict_reset.batch_size + (1,)
        dev = tensordict_reset.device
        tensordict_reset.set(self.reward_key, torch.zeros(shape, dtype=torch.float32, device=dev))
        tensordict_reset.set(self.done_key, torch.zeros(shape, dtype=torch.bool, device=dev))
        tensordict_reset.set(self.truncated_key, torch.zeros(shape, dtype=torch.bool, device=dev))
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline use on a transition tensordict with a ``"next"`` entry (e.g. relabelling)."""
        self._step(tensordict, tensordict.get("next"))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape + (1,)
        dev = observation_spec.device
        observation_spec[self.reward_key] = Unbounded(shape, dtype=torch.float32, device=dev)
        observation_spec[self.done_key] = Binary(n=1, shape=shape, dtype=torch.bool, device=dev)
        observation_spec[self.truncated_key] = Binary(n=1, shape=shape, dtype=torch.bool, device=dev)
        return observation_spec
