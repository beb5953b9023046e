"""How likely a random explore option is to discover each step of a grid map's solution.

DAQN finds an abstract transition only when some option run (at first, an explore option: uniform
random actions for up to ``step_cap`` steps) happens to complete it, and the paper warns that an
option a random policy cannot complete is never learned. For a sector design this gives a
measurable test: along the shortest solution (one life), the exact probability that one explore
run, started where the agent enters an abstract state, ends in the next abstract state of the
solution. With N_explore = 100 runs, p >= 0.03 finds the transition 95% of the time.

Example:
    >>> from daqn.envs import make_env
    >>> steps = solution_discovery(make_env("four_rooms"))
    >>> min(p for _, _, p in steps) > 0
    True
"""
from __future__ import annotations

from collections import deque

import numpy as np

from daqn.planner.oracle import CORE, gym_envs_of

GOAL = "goal"
DEATH = "death"


class _Abstraction:
    """F(true state) through the env's projection, cached per dynamics core."""

    def __init__(self, grid_env, projection):
        self.u, self.projection = grid_env, projection
        self.template = tuple(grid_env.get_state())
        self.cache: dict = {}

    def __call__(self, core: tuple) -> tuple:
        a = self.cache.get(core)
        if a is None:
            saved = self.u.get_state()
            self.u.set_state(tuple(core) + self.template[CORE:])
            a = tuple(int(v) for v in np.asarray(self.projection.project(self.u.current_info())[0]).reshape(-1))
            self.u.set_state(saved)
            self.cache[core] = a
        return a


def shortest_solution(grid_env) -> list[tuple]:
    """Dynamics cores from the start to the rewarding step (BFS, no life lost)."""
    root = tuple(grid_env.start_state()[:CORE])
    parent = {root: None}
    todo = deque([root])
    while todo:
        core = todo.popleft()
        for a in range(grid_env.action_space.n):
            nxt, reward, terminated = grid_env.successor(core, a)
            nxt = tuple(nxt)
            if nxt in parent or nxt[6] < core[6]:
                continue
            parent[nxt] = core
            if reward > 0:
                path = [nxt]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return path[::-1]
            if not terminated:
                todo.append(nxt)
    raise ValueError("shortest_solution: the goal cannot be reached without losing a life")


def random_walk_outcomes(grid_env, abstract_of, entry: tuple, steps: int = 500) -> dict:
    """Exact outcome distribution of one uniform-random option run from ``entry``.

    Keys: the abstract state the run ends in, :data:`GOAL` (reward), :data:`DEATH` (a life lost
    or a terminal trap); the probability of still being inside after ``steps`` is left out.
    """
    start = abstract_of(entry)
    n_actions = grid_env.action_space.n
    dist, outcome = {entry: 1.0}, {}
    for _ in range(steps):
        nxt_dist: dict = {}
        for core, p in dist.items():
            share = p / n_actions
            for a in range(n_actions):
                nxt, reward, terminated = grid_env.successor(core, a)
                nxt = tuple(nxt)
                if nxt[6] < core[6]:
                    key = DEATH
                elif reward > 0:
                    key = GOAL
                elif terminated:
                    key = DEATH
                else:
                    key = abstract_of(nxt)
                    if key == start:
                        nxt_dist[nxt] = nxt_dist.get(nxt, 0.0) + share
                        continue
                outcome[key] = outcome.get(key, 0.0) + share
        dist = nxt_dist
        if not dist:
            break
    return outcome


def solution_discovery(env, steps: int = 500) -> list[tuple[tuple, object, float]]:
    """``(abstract state, next abstract state or GOAL, p)`` for every abstract step of the solution.

    ``env`` is a grid env from :func:`daqn.envs.make_env` (its projection gives F); ``steps`` is
    the option step cap (the paper's 500).
    """
    u = gym_envs_of(env)[0]
    abstract_of = _Abstraction(u, env.projection)
    path = shortest_solution(u)
    out, entry = [], path[0]
    for i, core in enumerate(path[:-1]):
        here = abstract_of(core)
        if i and here != abstract_of(path[i - 1]):
            entry = core
        last = i == len(path) - 2
        target = GOAL if last else abstract_of(path[i + 1])
        if last or target != here:
            out.append((here, target, random_walk_outcomes(u, abstract_of, entry, steps).get(target, 0.0)))
    return out
