"""Entry points of the gymnasium ids ``daqn/FourRooms-v0`` and ``daqn/ToyMR-v0`` (``import daqn``
registers them).

Each returns the :class:`~daqn.envs.gridworld.env.GridWorldEnv` inside a :class:`GridTimeLimit` at
the env's own step limit, ``max_steps`` (default 10,000), so ``gym.make(id)`` shows its limit as any
gymnasium env does (a ``TimeLimit`` in the wrapper stack, ``env.spec.max_episode_steps``), and
``gym.make(id, max_steps=n)`` shows ``n``. ``max_steps=None`` (the paper's Toy MR) is no limit:
no wrapper, ``env.spec.max_episode_steps`` None.

Why not ``register(..., max_episode_steps=10_000)``: ``gym.make`` puts that ``TimeLimit`` on top of
whatever ``max_steps`` is asked for, so ``make_env(max_steps=None)`` (no limit) or
``max_steps=20_000`` would stop at 10,000, unless every caller passed ``max_episode_steps=-1``.
The registered spec (``gym.spec(id).max_episode_steps``) therefore stays None.
"""
from __future__ import annotations

import math

from gymnasium.wrappers import TimeLimit

from daqn.envs.gridworld.env import GridWorldEnv, make_toy_mr

__all__ = ["GridTimeLimit", "make_four_rooms_env", "make_toy_mr_env"]


class GridTimeLimit(TimeLimit):
    """``TimeLimit`` with the grid world's own rule: a terminal step is never also truncated.

    The env truncates at the same step (``truncated = not terminated and steps >= max_steps``);
    this wrapper makes the limit visible to gymnasium and changes no step's flags.
    """

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._elapsed_steps += 1
        if not terminated and self._elapsed_steps >= self._max_episode_steps:
            truncated = True
        return observation, reward, terminated, truncated, info


def _with_step_limit(env: GridWorldEnv):
    return env if math.isinf(env.max_steps) else GridTimeLimit(env, int(env.max_steps))


def make_four_rooms_env(**kwargs):
    """``gym.make("daqn/FourRooms-v0", **kwargs)``: :class:`GridWorldEnv` kwargs."""
    return _with_step_limit(GridWorldEnv(**kwargs))


def make_toy_mr_env(**kwargs):
    """``gym.make("daqn/ToyMR-v0", **kwargs)``: :func:`~daqn.envs.gridworld.env.make_toy_mr` kwargs."""
    return _with_step_limit(make_toy_mr(**kwargs))
