"""Train DAQN on an env of your own: FrozenLake (4x4, not slippery) with a hand-written abstraction.

    python examples/train_my_env.py --frames 30000                      # the goal gets its own value
    python examples/train_my_env.py --frames 30000 --abstraction quadrant  # quadrants only

docs/tutorial.md, sections 6 and 7. ``make_frozen_lake`` is also an env factory for daqn-train
(``_target_: train_my_env.make_frozen_lake`` with ``examples/`` on ``PYTHONPATH``).
"""
from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from torchrl.data import Unbounded
from torchrl.envs import GymWrapper

from daqn.abstraction import AbstractionSpec, Attribute, Projection
from daqn.envs.factory import wrap_with_abstraction

SIDE = 4  # the 4x4 lake; the goal is the last cell


class CellInInfo(gym.Wrapper):
    """Expose FrozenLake's true state (the cell index) in ``info``."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "cell": np.int64(obs)}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "cell": np.int64(obs)}


class OneHotCell(gym.ObservationWrapper):
    """The cell index as a one-hot uint8 vector: DAQN's L0 takes uint8 observations."""

    def __init__(self, env):
        super().__init__(env)
        self.n = int(env.observation_space.n)
        self.observation_space = gym.spaces.Box(0, 1, (self.n,), np.uint8)

    def observation(self, obs):
        out = np.zeros(self.n, np.uint8)
        out[int(obs)] = 1
        return out


class QuadrantProjection(Projection):
    """F(s) = which 2x2 quadrant of the 4x4 lake the agent is in (docs/tutorial.md, section 2)."""

    def __init__(self, env=None, side=SIDE):
        self.side = side
        self.spec = AbstractionSpec([Attribute("quadrant", 4)], ["in_goal_quadrant"])
        self.info_keys = {"cell": Unbounded((), dtype=torch.int64)}

    def project(self, info):
        row, col = divmod(int(info["cell"]), self.side)
        abstract = np.array([(row // 2) * 2 + col // 2], dtype=np.int64)
        return abstract, self.predicates(abstract)

    def predicates(self, abstract):
        return np.array([abstract[0] == 3])


class GoalProjection(QuadrantProjection):
    """The quadrants, and the goal cell as an abstract state of its own (value 4): reaching the
    goal becomes an option the planner can learn, not a needle inside quadrant 3."""

    def __init__(self, env=None, side=SIDE):
        super().__init__(env, side)
        self.spec = AbstractionSpec([Attribute("quadrant", 5)], ["at_goal"])

    def project(self, info):
        if int(info["cell"]) == self.side * self.side - 1:
            abstract = np.array([4], dtype=np.int64)
            return abstract, self.predicates(abstract)
        return super().project(info)

    def predicates(self, abstract):
        return np.array([abstract[0] == 4])


ABSTRACTIONS = {"goal": GoalProjection, "quadrant": QuadrantProjection}


def make_frozen_lake(seed=None, step_cap=20, abstraction="goal", max_steps=None, name=None, **gym_kwargs):
    """FrozenLake as a TorchRL env with the abstraction installed (also daqn-train's env ``_target_``).

    ``max_steps``: the episode limit (gymnasium's 100 when None); ``name`` is the config's, unused.
    """
    if max_steps is not None:
        gym_kwargs["max_episode_steps"] = int(max_steps)
    base = OneHotCell(CellInInfo(gym.make("FrozenLake-v1", is_slippery=False, **gym_kwargs)))
    env = wrap_with_abstraction(GymWrapper(base, categorical_action_encoding=True),
                                ABSTRACTIONS[abstraction](), step_cap=step_cap)
    if seed is not None:
        env.set_seed(seed)
    return env


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--abstraction", choices=sorted(ABSTRACTIONS), default="goal")
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-frames", type=int, default=1_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import daqn

    # --- the tutorial's example (docs/tutorial.md, section 6) ---------------------------------
    env = make_frozen_lake(seed=args.seed, abstraction=args.abstraction)
    eval_env = make_frozen_lake(seed=args.seed + 1, abstraction=args.abstraction)
    # a small env: the grid worlds' learning constants (env_name), 50 tries before an option is
    # known (20, Four Rooms', was too few here: the goal option was judged on an untrained head)
    agent = daqn.make_agent(env, env_name="four_rooms", seed=args.seed,
                            **{"planner.m": 50, "learner.learning_starts": 1000})
    frames, next_eval, reward = 0, args.eval_every, float("nan")
    for batch in agent.make_collector(env, frames_per_batch=50, total_frames=args.frames):
        frames += batch.numel()
        agent.observe(batch)
        if frames >= next_eval or frames >= args.frames:
            reward = agent.evaluate(eval_env, frames=args.eval_frames)
            stats = agent.stats()
            print(f"frames {frames:>7}  eval_reward {reward:.3f}  "
                  f"l1_states {stats['l1_states']}  l1_options {stats['l1_options']}", flush=True)
            next_eval += args.eval_every
    print(f"done: {args.abstraction} abstraction, {frames} frames, final eval_reward {reward:.3f}")
    return reward


if __name__ == "__main__":
    main()
