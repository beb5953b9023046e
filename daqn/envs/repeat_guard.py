"""An action mask that stops L0 from repeating an action that changed nothing.

Why: in a deterministic grid a wall bump leaves the observation as it was, so its true Q-value is
gamma times the best move's: the two differ by about (1 - gamma) V, 1% at gamma 0.99, well inside a
network's error. A greedy head whose bump scores above the move presses the wall until its option
times out; the evaluation dips of Four Rooms and Toy MR came from such a loop (docs/results.md, "Why
an evaluation dips"). Training's own windows act at epsilon 0.01, where a random step soon frees
the head, so they do not see it; an evaluation at 0.001 does.

:class:`RepeatGuard` is an env transform in TorchRL's ``action_mask`` convention: after each step
it marks the actions that were tried from the current observation without changing it, until the
observation changes (or the episode resets). ``QValueModule(action_mask_key="action_mask")`` then
takes the best action still allowed, so a bump happens once, not until the time-out. Random
actions (epsilon) stay uniform over all actions. The mask never rules out every action.

The grid worlds' envs carry it (``make_env``); ``agent.acting=no_repeat`` reads it, and adds it to
an env of your own that lacks it (:func:`ensure_repeat_guard`).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite
from torchrl.envs import EnvBase, Transform, TransformedEnv

from daqn.errors import ConfigError

__all__ = ["RepeatGuard", "ensure_repeat_guard", "next_mask", "MASK_KEY", "ACTINGS"]

MASK_KEY = "action_mask"
#: ``agent.acting``: how L0 picks its action from the Q-values
ACTINGS = ("epsilon_greedy", "no_repeat")


def next_mask(allowed: torch.Tensor, action: torch.Tensor, unchanged: torch.Tensor) -> torch.Tensor:
    """The mask after ``action`` (shape batch) from a state whose mask was ``allowed`` (batch + [n]):
    all allowed where the observation changed, else ``allowed`` without ``action`` (all allowed
    again once nothing is left)."""
    tried = allowed.clone()
    tried.scatter_(-1, action.long().unsqueeze(-1), False)
    tried |= ~tried.any(-1, keepdim=True)
    return torch.where(unchanged.unsqueeze(-1), tried, torch.ones_like(tried))


class RepeatGuard(Transform):
    """Writes ``action_mask``: False for each action tried from this observation that changed nothing.

    Args:
        num_actions: the size of the (categorical) action space.
        observation_key: the observation compared before and after each step.
        action_key: the action taken (integer index).
        mask_key: where the mask is written (read at the root by the policy).

    Example:
        >>> env = TransformedEnv(base_env, RepeatGuard(4))  # doctest: +SKIP
        >>> policy = make_policy(q_module, Categorical(4), action_mask_key="action_mask")  # doctest: +SKIP
    """

    def __init__(self, num_actions: int, observation_key: NestedKey = "observation",
                 action_key: NestedKey = "action", mask_key: NestedKey = MASK_KEY):
        if int(num_actions) < 1:
            raise ValueError(f"RepeatGuard: num_actions must be >= 1, got {num_actions}")
        super().__init__(in_keys=[observation_key], out_keys=[mask_key])
        self.num_actions = int(num_actions)
        self.observation_key, self.action_key, self.mask_key = observation_key, action_key, mask_key

    def _all_allowed(self, batch_size) -> torch.Tensor:
        return torch.ones(*batch_size, self.num_actions, dtype=torch.bool, device=self.parent.device
                          if self.parent is not None else None)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        mask = self._all_allowed(tensordict_reset.batch_size)
        if tensordict is not None and "_reset" in tensordict.keys() and tensordict.get(self.mask_key, None) is not None:
            # a partial reset of a batched env: the envs that did not reset keep their mask
            reset = tensordict.get("_reset").reshape(mask.shape[:-1])
            mask = torch.where(reset.unsqueeze(-1), mask, tensordict.get(self.mask_key))
        tensordict_reset.set(self.mask_key, mask)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        before = tensordict.get(self.observation_key, None)
        after = next_tensordict.get(self.observation_key, None)
        action = tensordict.get(self.action_key, None)
        if before is None or after is None or action is None:
            missing = [k for k, v in ((self.observation_key, before), (self.action_key, action)) if v is None]
            raise KeyError(f"RepeatGuard: the step has no {missing or [self.observation_key]!r} "
                           f"(it compares the observation before and after the action)")
        batch = next_tensordict.batch_size
        allowed = tensordict.get(self.mask_key, None)
        if not batch:  # one env: almost every step moves, and then one comparison is all it costs
            if allowed is None or not torch.equal(before, after):
                mask = torch.ones(self.num_actions, dtype=torch.bool, device=after.device)
            else:
                mask = allowed.clone()
                mask[int(action)] = False
                if not mask.any():
                    mask.fill_(True)
        else:
            if allowed is None:
                allowed = self._all_allowed(batch)
            unchanged = (before == after).reshape(*batch, -1).all(-1)
            mask = next_mask(allowed, action.reshape(batch), unchanged)
        next_tensordict.set(self.mask_key, mask)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, self.num_actions)
        observation_spec[self.mask_key] = Binary(n=self.num_actions, shape=shape, dtype=torch.bool,
                                                 device=observation_spec.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("RepeatGuard works on env steps only: append it to a TransformedEnv")


def ensure_repeat_guard(env: EnvBase) -> None:
    """Give ``env`` a :class:`RepeatGuard` unless it already writes ``action_mask``."""
    if MASK_KEY in env.observation_spec.keys():
        return
    if not isinstance(env, TransformedEnv):
        raise ConfigError(f"agent.acting=no_repeat reads {MASK_KEY!r}, which this {type(env).__name__} does not "
                          f"write: build each env copy with daqn.envs.repeat_guard.RepeatGuard appended")
    env.append_transform(RepeatGuard(int(env.action_spec.space.n)))
