"""head_audit.rollout on the real Four Rooms grid: greedy wall bumps stall, epsilon frees them."""
import numpy as np
import torch

from daqn.head_audit import rollout, start_cells
from daqn.envs.factory import make_env
from daqn.planner.oracle import gym_envs_of


def always_up(obs, option):
    """A head whose greedy action is always 'up' (action 0)."""
    return torch.tensor([[1.0, 0.0, 0.0, 0.0]])


def test_greedy_wall_bump_times_out_and_epsilon_escapes_it():
    env = make_env("four_rooms", seed=0)
    try:
        env.reset()
        grid, projection = gym_envs_of(env)[0], env.projection
        here = tuple(int(v) for v in projection.abstract_of(grid.current_info()))
        cells = start_cells(grid, projection, here)
        assert cells, "the start room has floor cells"
        # a cell whose 'up' is a wall: the agent stays where it is for ever
        stuck = next(c for c in cells if grid.transition(c, 0)[0][1:3] == (c.x, c.y))
        goal = (-1,) * len(here)  # unreachable: only 'other', 'died' or 'timeout' can end a run
        assert rollout(grid, projection, always_up, 1, stuck, goal, 50) == ("timeout", 50)
        end, steps = rollout(grid, projection, always_up, 1, stuck, goal, 2000, epsilon=1.0,
                             rng=np.random.default_rng(0))
        assert end in ("other", "died") and 1 <= steps < 2000  # a random walk leaves the room
        # the same generator seed replays the same run
        again = rollout(grid, projection, always_up, 1, stuck, goal, 2000, epsilon=1.0,
                        rng=np.random.default_rng(0))
        assert again == (end, steps)
    finally:
        env.close()


def test_the_no_repeat_audit_walks_on_where_the_greedy_one_presses_the_wall():
    env = make_env("four_rooms", seed=0)
    try:
        env.reset()
        grid, projection = gym_envs_of(env)[0], env.projection
        here = tuple(int(v) for v in projection.abstract_of(grid.current_info()))
        stuck = next(c for c in start_cells(grid, projection, here) if grid.transition(c, 0)[0][1:3] == (c.x, c.y))
        goal = (-1,) * len(here)
        assert rollout(grid, projection, always_up, 1, stuck, goal, 500) == ("timeout", 500)
        assert tuple(int(v) for v in grid.current_info()["cell"]) == (stuck.x, stuck.y)
        # trying each cell's actions in turn, the same head walks through the room and out of it
        end, steps = rollout(grid, projection, always_up, 1, stuck, goal, 500, no_repeat=True)
        assert end == "other" and steps < 500
    finally:
        env.close()
