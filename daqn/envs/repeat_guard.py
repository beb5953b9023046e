"""An action mask that keeps a greedy L0 head out of loops: no action repeated before the others.

Why: in a deterministic grid a wall bump leaves the observation as it was, so its true Q-value is
gamma times the best move's: the two differ by about (1 - gamma) V, 1% at gamma 0.99, well inside a
network's error. A greedy head whose bump scores above the move presses the wall until its option
times out, and two cells whose best moves point at each other are the same loop with two steps;
the evaluation dips of Four Rooms came from both (docs/results.md, "Why an evaluation dips").
Training's own windows act at epsilon 0.01, where a random step soon frees the head, so they do
not see it; an evaluation at 0.001 does.

:class:`RepeatGuard` is an env transform in TorchRL's ``action_mask`` convention. Within an option
run (``option_steps`` restarts at 0 with each option; without option keys, an episode), it counts
how often each action was taken from each observation, and allows from the next observation only
the actions taken least often from it. ``QValueModule(action_mask_key="action_mask")`` then takes
the best of those: on a first visit the greedy action; back at a cell, the best action not yet
tried from there. A working head never revisits a cell, so it is untouched; a looping one walks
on, and in a finite deterministic world a walk that tries each cell's actions in turn reaches every
reachable cell (a rotor-router walk), so the option's goal too. Random actions (epsilon) stay
uniform over all actions. The mask never rules out every action.

The grid worlds' envs carry it (``make_env``); ``agent.acting=no_repeat``
(:class:`daqn.agents.strategies.NoRepeat`) reads it, and adds it to an env of your own that lacks
it (:func:`ensure_repeat_guard`).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite
from torchrl.envs import EnvBase, Transform, TransformedEnv

from daqn.errors import ConfigError

__all__ = ["RepeatGuard", "RunMemory", "ensure_repeat_guard", "MASK_KEY"]

MASK_KEY = "action_mask"


class RunMemory:
    """How often each action was taken from each observation in one option run."""

    def __init__(self, num_actions: int):
        self.num_actions = int(num_actions)
        self.counts: dict[bytes, list[int]] = {}

    def clear(self) -> None:
        self.counts.clear()

    def record(self, observation: torch.Tensor, action: int) -> None:
        key = observation.cpu().numpy().tobytes()
        counts = self.counts.get(key)
        if counts is None:
            counts = self.counts[key] = [0] * self.num_actions
        counts[int(action)] += 1

    def allowed(self, observation: torch.Tensor) -> list[bool] | None:
        """The actions taken least often from ``observation`` in this run (None: never there, all)."""
        counts = self.counts.get(observation.cpu().numpy().tobytes())
        if counts is None:
            return None
        least = min(counts)
        return [c == least for c in counts]


class RepeatGuard(Transform):
    """Writes ``action_mask``: the actions taken least often from this observation in this run.

    Args:
        num_actions: the size of the (categorical) action space.
        observation_key: the observation the counts are kept by.
        action_key: the action taken (integer index).
        mask_key: where the mask is written (read at the root by the policy).
        run_key: a step counter that is 0 on the first step of each option run (the option keys'
            ``option_steps``); an env without it counts over the episode.

    Example:
        >>> env = TransformedEnv(base_env, RepeatGuard(4))  # doctest: +SKIP
        >>> policy = make_policy(q_module, Categorical(4), action_mask_key="action_mask")  # doctest: +SKIP
    """

    def __init__(self, num_actions: int, observation_key: NestedKey = "observation",
                 action_key: NestedKey = "action", mask_key: NestedKey = MASK_KEY,
                 run_key: NestedKey = "option_steps"):
        if int(num_actions) < 1:
            raise ValueError(f"RepeatGuard: num_actions must be >= 1, got {num_actions}")
        super().__init__(in_keys=[observation_key], out_keys=[mask_key])
        self.num_actions = int(num_actions)
        self.observation_key, self.action_key, self.mask_key, self.run_key = (
            observation_key, action_key, mask_key, run_key)
        self._runs: list[RunMemory] = []  # one per env of the batch

    def _memories(self, n: int) -> list[RunMemory]:
        while len(self._runs) < n:
            self._runs.append(RunMemory(self.num_actions))
        return self._runs

    def _all_allowed(self, batch_size) -> torch.Tensor:
        return torch.ones(*batch_size, self.num_actions, dtype=torch.bool, device=self.parent.device
                          if self.parent is not None else None)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        mask = self._all_allowed(batch)
        memories = self._memories(batch.numel())
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is not None and tensordict.get(self.mask_key, None) is not None:
            # a partial reset of a batched env: the envs that did not reset keep their mask and counts
            reset = reset.reshape(batch)
            mask = torch.where(reset.unsqueeze(-1), mask, tensordict.get(self.mask_key))
            for i in reset.reshape(-1).nonzero().reshape(-1).tolist():
                memories[i].clear()
        else:
            for memory in memories:
                memory.clear()
        tensordict_reset.set(self.mask_key, mask)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        before = tensordict.get(self.observation_key, None)
        after = next_tensordict.get(self.observation_key, None)
        action = tensordict.get(self.action_key, None)
        if before is None or after is None or action is None:
            missing = [k for k, v in ((self.observation_key, before), (self.action_key, action)) if v is None]
            raise KeyError(f"RepeatGuard: the step has no {missing or [self.observation_key]!r} "
                           f"(it counts the actions taken from each observation)")
        batch = next_tensordict.batch_size
        steps = tensordict.get(self.run_key, None)
        if not batch:  # one env, every step: python scalars, no per-step tensor bookkeeping
            allowed = self._advance(self._memories(1)[0], 1 if steps is None else int(steps), before,
                                    int(action), after)
            mask = torch.ones(self.num_actions, dtype=torch.bool, device=after.device) if allowed is None else \
                torch.tensor(allowed, device=after.device)
        else:
            n = batch.numel()
            steps = steps.reshape(n).tolist() if steps is not None else [1] * n
            before, after, action = before.reshape(n, -1), after.reshape(n, -1), action.reshape(n).tolist()
            mask = torch.ones(n, self.num_actions, dtype=torch.bool, device=after.device)
            for i, memory in enumerate(self._memories(n)[:n]):
                allowed = self._advance(memory, steps[i], before[i], action[i], after[i])
                if allowed is not None:
                    mask[i] = torch.tensor(allowed)
            mask = mask.reshape(*batch, self.num_actions)
        next_tensordict.set(self.mask_key, mask)
        return next_tensordict

    @staticmethod
    def _advance(memory: RunMemory, step: int, before, action: int, after) -> list[bool] | None:
        if step == 0:  # the first step of an option run
            memory.clear()
        memory.record(before, action)
        return memory.allowed(after)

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
