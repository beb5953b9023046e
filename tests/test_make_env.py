"""make_env: grid worlds pass check_env_specs, overrides and abstraction selection, batching."""
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.data import Unbounded
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from daqn.abstraction import AbstractionSpec, GridWorldProjection, Projection
from daqn.envs.factory import ENV_NAMES, make_env, resolve_projection

UP = 0


@pytest.mark.parametrize("name", ["four_rooms", "toy_mr"])
def test_check_env_specs(name):
    env = make_env(name, seed=0)
    check_env_specs(env)
    assert env.abstraction is env.projection.spec
    assert isinstance(env.abstraction, AbstractionSpec)
    td = env.rollout(5)
    assert td["action"].dtype == torch.int64 and td["action"].shape == (5,)
    assert td["observation"].dtype == torch.uint8
    for key in ("option_reward", "option_done", "option_truncated"):
        assert td["next", key].shape == (5, 1)


def test_toy_mr_attribute_order():
    attrs = make_env("toy_mr").abstraction.attributes
    assert attrs[:3] == ["room", "sector", "keys_held"]
    keys = [a for a in attrs if a.startswith("key_")]
    doors = [a for a in attrs if a.startswith("door_")]
    assert attrs == attrs[:3] + keys + doors and keys == [f"key_{i}" for i in range(len(keys))]
    assert len(keys) > 0 and len(doors) > 0


def test_unknown_name_lists_choices():
    with pytest.raises(ValueError, match="unknown env 'pong'.*four_rooms, toy_mr, montezuma, venture"):
        make_env("pong")
    assert set(ENV_NAMES) == {"four_rooms", "toy_mr", "montezuma", "venture"}


def test_pixels_are_renamed_observation():
    env = make_env("four_rooms", obs_mode="pixels")
    td = env.reset()
    assert "pixels" not in td.keys() and td["observation"].shape == (84, 84)


def test_grid_overrides_reach_the_env():
    env = make_env("four_rooms", lives=3, max_steps=3, step_cap=100)
    td = env.reset()
    assert int(td["lives"]) == 3
    # UP from the start cell is a wall: the agent stays, the env truncates after 3 steps
    trunc, option_trunc, option_done = [], [], []
    for _ in range(3):
        td = env.step(td.set("action", torch.tensor(UP)))
        trunc.append(td["next", "truncated"].item())
        option_trunc.append(td["next", "option_truncated"].item())
        option_done.append(td["next", "option_done"].item())
        td = env.step_mdp(td)
    assert trunc == [False, False, True] and option_trunc == [False, False, True]
    assert option_done == [False, False, False]


def test_step_cap_override_truncates_option():
    env = make_env("four_rooms", step_cap=2)
    td = env.reset()
    td.update(dict(option_start=td["abstract"], option_goal=torch.full_like(td["abstract"], -1),
                   option_steps=torch.tensor(1), action=torch.tensor(UP)))
    nxt = env.step(td)["next"]
    assert nxt["option_truncated"].item() and not nxt["option_done"].item()


def test_seeded_sticky_actions_reproducible():
    def run():
        env = make_env("toy_mr", seed=3, repeat_action_probability=0.5)
        torch.manual_seed(0)
        return env.rollout(30, break_when_any_done=False)["next", "abstract"]

    assert torch.equal(run(), run())


class RoomOnly(Projection):
    """Room-only abstraction of any grid world (a user's own small class)."""

    def __init__(self, num_rooms=24):
        self.spec = AbstractionSpec([("room", num_rooms)], [])
        self.info_keys = {"room": Unbounded((), dtype=torch.int64)}

    def project(self, info):
        return np.array([int(info["room"])]), np.zeros(0, dtype=bool)


@pytest.mark.parametrize("abstraction", [RoomOnly(24), RoomOnly, f"{__name__}.RoomOnly"])
def test_abstraction_instance_class_or_path(abstraction):
    env = make_env("toy_mr", abstraction=abstraction)
    assert env.abstraction.attributes == ["room"]
    check_env_specs(env)


def test_abstraction_hydra_node():
    from omegaconf import OmegaConf

    node = OmegaConf.create({"_target_": "daqn.abstraction.GridWorldProjection", "use_sectors": False})
    env = make_env("toy_mr", abstraction=node)
    assert isinstance(env.projection, GridWorldProjection)
    assert env.abstraction.attributes[:2] == ["room", "keys_held"]


def test_bad_abstraction_errors():
    with pytest.raises(ValueError, match="could not be imported"):
        resolve_projection("no_such_pkg.Projection")
    with pytest.raises(ValueError, match="_target_"):
        resolve_projection({"use_sectors": False})
    with pytest.raises(TypeError, match="must be a Projection, class, factory or dotted path"):
        resolve_projection(object())
    with pytest.raises(TypeError, match="not a projection: it has no 'spec'"):
        resolve_projection(lambda: object())


def test_serial_batched_env():
    env = make_env("toy_mr", num_envs=2, seed=0)
    assert isinstance(env, SerialEnv) and env.batch_size == (2,)
    assert env.abstraction.attributes[:2] == ["room", "sector"]
    check_env_specs(env)
    td = env.rollout(4)
    assert td["next", "abstract"].shape == (2, 4, env.abstraction.num_attributes)
    env.close()


@pytest.mark.skipif(not os.environ.get("DAQN_TEST_PARALLEL"),
                    reason="ParallelEnv start-up takes ~18 s on this machine; set DAQN_TEST_PARALLEL=1")
def test_parallel_batched_env():
    env = make_env("four_rooms", num_envs=2, parallel=True, seed=0)
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "abstract"].shape == (2, 5, env.abstraction.num_attributes)
    env.close()


def test_atari_dispatch():
    pytest.importorskip("daqn.envs.atari")
    env = make_env("montezuma", seed=0)
    assert env.abstraction.attributes[0] == "room"
    assert "abstract" in env.observation_spec.keys() and "option_done" in env.observation_spec.keys()


def test_trap_life_loss_ends_option_in_toy_mr():
    env = make_env("toy_mr", lives=2)
    td = env.reset()
    grid = env.base_env._env.unwrapped
    moves = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0)}
    # a floor cell (code 0) 4-adjacent to a trap (code 4), and the action stepping onto the trap
    room, x, y, action = next(
        (r, x, y, a) for r, room in enumerate(grid.grid_map.rooms) for y, row in enumerate(room.cells)
        for x, c in enumerate(row) if int(c) == 0 for a, (dx, dy) in moves.items()
        if 0 <= y + dy < len(room.cells) and 0 <= x + dx < len(row) and int(room.cells[y + dy][x + dx]) == 4)
    grid.set_state(grid.get_state()._replace(room=room, x=x, y=y, entry_x=x, entry_y=y))
    start = torch.as_tensor(env.projection(grid.current_info())[0])
    td["abstract"] = start  # the explore option starts here
    td = env.step(td.set("action", torch.tensor(action)))["next"]
    assert int(td["lives"]) == 1 and not td["terminated"].item()
    # respawned in the same abstract state: only the life loss ends the option
    assert torch.equal(td["abstract"], start)
    assert td["option_done"].item() and not td["option_truncated"].item()


ORIGINAL_MAP = Path(__file__).resolve().parents[2] / "shared" / "reference" / "original-daqn-maps" / "full_mr_map.txt"


@pytest.mark.skipif(not ORIGINAL_MAP.is_file(), reason="the original maps live in ../shared")
def test_a_map_of_ones_own_is_paired_with_its_own_sectors_or_none(tmp_path):
    import shutil

    import gymnasium as gym

    import daqn  # noqa: F401 - registers the ids

    paired = gym.make("daqn/ToyMR-v0", map_file=str(ORIGINAL_MAP)).unwrapped
    assert Path(paired.sector_file).name == "full_mr_map_abs.txt" and paired.sector_map is not None
    lone = tmp_path / "full_mr_map.txt"
    shutil.copy(ORIGINAL_MAP, lone)  # no sector file beside it: no sectors, never the project's
    alone = gym.make("daqn/ToyMR-v0", map_file=str(lone)).unwrapped
    assert alone.sector_file is None and alone.sector_map is None
    assert Path(gym.make("daqn/ToyMR-v0").unwrapped.sector_file).name == "toy_mr_abs.txt"


def time_limits(gym_env) -> list:
    """The step limits of the ``TimeLimit`` wrappers in a gymnasium wrapper stack."""
    from gymnasium.wrappers import TimeLimit

    limits = []
    while hasattr(gym_env, "env"):
        if isinstance(gym_env, TimeLimit):
            limits.append(gym_env._max_episode_steps)
        gym_env = gym_env.env
    return limits


@pytest.mark.parametrize("env_id", ["daqn/FourRooms-v0", "daqn/ToyMR-v0"])
def test_gym_ids_show_the_env_step_limit(env_id):
    import inspect

    import gymnasium as gym

    import daqn  # noqa: F401 - registers the ids
    from daqn.envs.gridworld import GridWorldEnv

    default = inspect.signature(GridWorldEnv).parameters["max_steps"].default
    env = gym.make(env_id)
    assert default == 10_000 and time_limits(env) == [default] and env.spec.max_episode_steps == default
    assert env.unwrapped.max_steps == default
    env = gym.make(env_id, max_steps=7)
    assert time_limits(env) == [7] and env.spec.max_episode_steps == 7
    env = gym.make(env_id, max_steps=None)  # the paper's Toy MR: no limit, no TimeLimit
    assert time_limits(env) == [] and env.spec.max_episode_steps is None and env.unwrapped.max_steps == float("inf")
    # not on the registered spec, where gym.make would stack it on top of any max_steps asked for
    assert gym.spec(env_id).max_episode_steps is None


def test_the_gym_time_limit_keeps_the_env_flags_on_a_terminal_last_step(tmp_path):
    import gymnasium as gym

    import daqn  # noqa: F401 - registers the ids

    path = tmp_path / "corridor.txt"
    path.write_text("0 0 2 1\nS0\n\n1 0 1 1\nG\n")  # two steps right reach the goal room
    RIGHT = 1
    env = gym.make("daqn/FourRooms-v0", map_file=str(path), max_steps=2)
    env.reset(seed=0)
    assert env.step(RIGHT)[2:4] == (False, False)
    assert env.step(RIGHT)[2:4] == (True, False)  # terminal on the limit's step: not truncated too
    env.reset(seed=0)
    LEFT = 3  # off the map's edge: no move
    assert env.step(LEFT)[2:4] == (False, False) and env.step(LEFT)[2:4] == (False, True)
    env = gym.make("daqn/FourRooms-v0", map_file=str(path), max_steps=1)
    env.reset(seed=0)
    assert env.step(RIGHT)[2:4] == (False, True)


@pytest.mark.parametrize("name", ["four_rooms", "toy_mr"])
def test_make_env_and_the_training_configs_keep_their_step_limits(name):
    from hydra import compose, initialize_config_dir

    from daqn.train import CONF_DIR, build_envs

    for max_steps, limits in ((None, []), (3, [3]), (20_000, [20_000])):
        env = make_env(name, max_steps=max_steps)
        assert time_limits(env.base_env._env) == limits
        assert env.base_env._env.unwrapped.max_steps == (float("inf") if max_steps is None else max_steps)
        env.close()
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfgs = {protocol: compose("config", overrides=[f"env={name}", f"eval={protocol}", "collector.num_envs=1"])
                for protocol in ("quick", "original")}
    for protocol, eval_limit in (("quick", 10_000), ("original", 4_500)):
        assert cfgs[protocol].env.max_steps == 10_000
        env, eval_env = build_envs(cfgs[protocol])
        try:
            for e, limit in ((env, 10_000), (eval_env, eval_limit)):
                assert e.base_env._env.unwrapped.max_steps == limit and time_limits(e.base_env._env) == [limit]
        finally:
            env.close()
            eval_env.close()
