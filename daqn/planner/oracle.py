"""OracleL0: perfect L0 skills for the grid worlds (``agent.l0=oracle``).

For the running option it finds, by breadth-first search over the true grid state, a path to
the requested abstract goal that never leaves the option's start abstract state (and never
loses a life), and plays it; when no such path exists the skill fails (acts randomly), as
does every explore option. Plans are cached per (start, goal, true state), so an option
searches once and then only looks up its next action.

The search uses the grid env's side-effect-free ``successor(core, action)`` and projects a
true state by temporarily restoring it on the (unwrapped) env with ``set_state`` and reading
``current_info()``; the live state is restored afterwards.

Example:
    >>> env = make_env("four_rooms", step_cap=100)
    >>> oracle = OracleL0(env)
    >>> td = oracle(td)          # reads option_start / option_goal, writes action
"""
from __future__ import annotations

from collections import deque

import numpy as np
import torch
from tensordict import TensorDictBase

from daqn import fast_paths

CORE = 9  # GridState fields that define the dynamics (without step count / last action)


def gym_envs_of(env) -> list:
    """The unwrapped gymnasium grid env(s) behind a TorchRL env (single or SerialEnv)."""
    subs = fast_paths.serial_env_members(env)
    if subs:
        return [e for sub in subs for e in gym_envs_of(sub)]
    base = getattr(env, "base_env", env)
    gym_env = getattr(base, "unwrapped", None)  # a TorchRL gym wrapper forwards it to the gym env
    if gym_env is None or not hasattr(gym_env, "get_state"):
        raise TypeError(
            f"OracleL0: cannot reach a gymnasium env from {type(env).__name__}; expected a "
            f"TransformedEnv around GymEnv (env.base_env.unwrapped) or an in-process SerialEnv of those "
            f"(ParallelEnv workers live in other processes)"
        )
    u = gym_env.unwrapped
    for attr in ("get_state", "set_state", "current_info", "successor"):
        if not hasattr(u, attr):
            raise TypeError(f"OracleL0: {type(u).__name__} has no {attr}(); the oracle needs the grid env API")
    return [u]


class OracleL0:
    """Perfect skills by search; a policy-like callable on the TensorDict.

    Args:
        env: the TorchRL env (TransformedEnv around GymEnv, or an in-process SerialEnv).
        projection: F with ``project(info) -> (abstract, predicates)``; default ``env.projection``.
        num_actions: grid actions (4).
        max_nodes: search budget per plan before giving up (the skill then fails).
        seed: RNG of the random actions.
        epsilon: chance of a random action instead of the plan's (evaluation runs act as the
            learned L0 is evaluated, at ``eval.epsilon``; training plays the plan).
    """

    in_keys = ["option_start", "option_goal"]
    out_keys = ["action"]

    def __init__(self, env, projection=None, num_actions: int = 4, max_nodes: int = 200_000, seed: int = 0,
                 epsilon: float = 0.0):
        self.env = env
        self.epsilon = epsilon
        self.gym_envs = gym_envs_of(env)
        self.projection = projection if projection is not None else getattr(env, "projection", None)
        if self.projection is None or not hasattr(self.projection, "project"):
            raise TypeError("OracleL0: need a projection with project(info); pass projection= or use make_env")
        self.num_actions, self.max_nodes = int(num_actions), int(max_nodes)
        self.rng = np.random.default_rng(seed)
        self._plans: dict = {}  # (start, goal, core) -> action, or None when no path
        self._abstract: dict = {}  # core -> abstract tuple
        self.searches = 0
        self.failures = 0

    # ---------------------------------------------------------------- search
    def _abstract_of(self, u, core: tuple, template) -> tuple:
        a = self._abstract.get(core)
        if a is None:
            u.set_state(tuple(core) + tuple(template[CORE:]))
            a = tuple(int(v) for v in np.asarray(self.projection.project(u.current_info())[0]).reshape(-1))
            self._abstract[core] = a
        return a

    def _search(self, u, start: tuple, goal: tuple, snapshot) -> None:
        """BFS inside ``start``; caches the first action of the path from every node on it."""
        self.searches += 1
        root = tuple(snapshot[:CORE])
        parent = {root: None}
        todo = deque([root])
        found = None
        try:
            while todo and found is None and len(parent) < self.max_nodes:
                core = todo.popleft()
                for a in range(self.num_actions):
                    nxt, _, terminated = u.successor(core, a)
                    nxt = tuple(nxt)
                    if nxt in parent or nxt[6] < core[6]:  # visited, or a life lost
                        continue
                    abstract = self._abstract_of(u, nxt, snapshot)
                    if abstract == goal:
                        parent[nxt] = (core, a)
                        found = nxt
                        break
                    if terminated or abstract != start:
                        continue
                    parent[nxt] = (core, a)
                    todo.append(nxt)
        finally:
            u.set_state(snapshot)
        if found is None:
            self.failures += 1
            self._plans[(start, goal, root)] = None
            return
        node = found
        while parent[node] is not None:
            prev, a = parent[node]
            self._plans[(start, goal, prev)] = a
            node = prev

    def action_for(self, index: int, start, goal) -> int:
        """The oracle's action for env ``index`` running an option ``start -> goal``."""
        goal = tuple(int(v) for v in np.asarray(goal).reshape(-1))
        if not goal or goal[0] < 0 or self.epsilon and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.num_actions))  # explore option, or epsilon
        start = tuple(int(v) for v in np.asarray(start).reshape(-1))
        u = self.gym_envs[index]
        snapshot = u.get_state()
        key = (start, goal, tuple(snapshot[:CORE]))
        if key not in self._plans:
            self._search(u, start, goal, snapshot)
        a = self._plans[key]
        return int(self.rng.integers(self.num_actions)) if a is None else int(a)

    # ---------------------------------------------------------------- policy
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        n_env = len(self.gym_envs)
        starts = td.get("option_start").reshape(n_env, -1).cpu().numpy()
        goals = td.get("option_goal").reshape(n_env, -1).cpu().numpy()
        acts = [self.action_for(i, starts[i], goals[i]) for i in range(n_env)]
        td.set("action", torch.tensor(acts, dtype=torch.int64, device=td.device).reshape(td.batch_size))
        return td

    @property
    def epsilon(self) -> float:
        return self._epsilon

    @epsilon.setter
    def epsilon(self, value: float) -> None:
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"OracleL0: epsilon must be in [0, 1], got {value}")
        self._epsilon = float(value)

    def clear_cache(self) -> None:
        self._plans.clear()
        self._abstract.clear()
