"""TorchRL wrapper of the chain MDP (tests/chain_mdp.py) that writes ``abstract``,
``predicates`` and the option signal keys itself, plus a scripted option-conditioned L0.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from chain_mdp import (NUM_ACTIONS, is_goal, predicates, reachable_states, scripted_action,  # noqa: F401
                       start_state, step_action)


class ChainEnv(EnvBase):
    """TorchRL env of the chain MDP writing ``abstract``, ``predicates`` and the option signals.

    Args:
        batch_size: [] or [B].
        max_steps: episode truncation.
        step_cap: option truncation when ``option_steps + 1 >= step_cap``.
    """

    def __init__(self, batch_size=(), max_steps: int = 200, step_cap: int = 20, seed: int = 0):
        super().__init__(batch_size=torch.Size(batch_size))
        self.max_steps, self.step_cap = max_steps, step_cap
        bs = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*bs, 4), dtype=torch.float32),
            abstract=Unbounded(shape=(*bs, 4), dtype=torch.int64),
            predicates=Binary(n=2, shape=(*bs, 2), dtype=torch.bool),
            t=Unbounded(shape=(*bs, 1), dtype=torch.int64),
            option_reward=Unbounded(shape=(*bs, 1), dtype=torch.float32),
            option_done=Categorical(2, shape=(*bs, 1), dtype=torch.bool),
            option_truncated=Categorical(2, shape=(*bs, 1), dtype=torch.bool),
            shape=bs,
        )
        self.action_spec = Categorical(NUM_ACTIONS, shape=bs, dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(*bs, 1), dtype=torch.float32)
        self._state = torch.zeros(*bs, 4, dtype=torch.int64)
        self._t = torch.zeros(*bs, 1, dtype=torch.int64)

    def _obs(self) -> TensorDict:
        flat = self._state.reshape(-1, 4)
        preds = torch.tensor([predicates(s.tolist()) for s in flat], dtype=torch.bool)
        return TensorDict({
            "observation": self._state.float(),
            "abstract": self._state.clone(),
            "predicates": preds.reshape(*self.batch_size, 2),
            "t": self._t.clone(),
        }, batch_size=self.batch_size)

    def _reset(self, tensordict=None, **kwargs):
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(tuple(self.batch_size))
        start = torch.tensor(start_state(), dtype=torch.int64)
        if mask is None or not self.batch_size:
            self._state[...] = start
            self._t[...] = 0
        else:
            self._state[mask] = start
            self._t[mask] = 0
        out = self._obs()
        out.update({
            "option_reward": torch.zeros(*self.batch_size, 1),
            "option_done": torch.zeros(*self.batch_size, 1, dtype=torch.bool),
            "option_truncated": torch.zeros(*self.batch_size, 1, dtype=torch.bool),
        })
        return out

    def _step(self, tensordict):
        actions = tensordict["action"].reshape(-1)
        flat = self._state.reshape(-1, 4)
        new = torch.tensor([step_action(s.tolist(), int(a)) for s, a in zip(flat, actions)],
                           dtype=torch.int64)
        self._state = new.reshape(*self.batch_size, 4)
        self._t = self._t + 1
        goal_hit = torch.tensor([is_goal(s) for s in new], dtype=torch.bool).reshape(*self.batch_size, 1)
        start = tensordict["option_start"].reshape(-1, 4)
        goal = tensordict["option_goal"].reshape(-1, 4)
        steps = tensordict["option_steps"].reshape(-1)
        left = (new != start).any(-1).reshape(*self.batch_size, 1)
        reached = (new == goal).all(-1).reshape(*self.batch_size, 1)
        truncated = self._t >= self.max_steps
        out = self._obs()
        out.update({
            "reward": goal_hit.float(),
            "terminated": goal_hit,
            "truncated": truncated & ~goal_hit,
            "done": goal_hit | truncated,
            "option_reward": reached.float(),
            "option_done": left | goal_hit,
            "option_truncated": ((steps + 1) >= self.step_cap).reshape(*self.batch_size, 1) | truncated,
        })
        return out

    def _set_seed(self, seed):
        return seed


class ScriptedPolicy:
    """Deterministic L0 for ChainEnv reading ``abstract`` and ``option_goal`` (TensorDict in/out).
    Acts randomly with probability ``epsilon`` (so explore options, at epsilon 1, act randomly)."""

    def __init__(self, seed: int = 0, use_epsilon: bool = True):
        self.rng = np.random.default_rng(seed)
        self.use_epsilon = use_epsilon

    def __call__(self, td):
        states = td["abstract"].reshape(-1, 4).tolist()
        goals = td["option_goal"].reshape(-1, 4).tolist()
        eps = td["epsilon"].reshape(-1).tolist()
        acts = []
        for s, g, e in zip(states, goals, eps):
            if g[0] < 0 or (self.use_epsilon and self.rng.random() < e):
                acts.append(int(self.rng.integers(NUM_ACTIONS)))
            else:
                acts.append(scripted_action(s, g, self.rng))
        td.set("action", torch.tensor(acts, dtype=torch.int64).reshape(td["abstract"].shape[:-1]))
        return td
