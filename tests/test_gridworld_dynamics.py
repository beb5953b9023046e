"""GridWorldEnv rules, one at a time, on small inline maps; observations, info and state API."""
import pickle

import gymnasium as gym
import numpy as np
import pytest

import daqn  # noqa: F401  (registers the gymnasium ids)
from daqn.envs.gridworld import GridWorldEnv

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3


@pytest.fixture
def make(tmp_path):
    def _make(text, sectors=None, **kwargs):
        path = tmp_path / "map.txt"
        path.write_text(text)
        sector_path = None
        if sectors is not None:
            sector_path = tmp_path / "sectors.txt"
            sector_path.write_text(sectors)
        env = GridWorldEnv(path, sector_path, **kwargs)
        obs, info = env.reset(seed=0)
        return env, info

    return _make


def cell(info):
    return tuple(int(v) for v in info["cell"])


# two rooms side by side, a wall-only room above the left one
EDGES = "0 0 3 3\n101\nS00\n111\n\n1 0 3 3\n111\n001\n111\n\n0 -1 3 3\n111\n111\n111\n"


def test_moving_into_a_wall_or_off_an_edge_without_neighbour_is_no_move(make):
    env, info = make(EDGES)
    assert cell(info) == (0, 1) and int(info["room"]) == 0
    for action in (LEFT, DOWN):  # LEFT leaves the map (no room at (-1,0)); DOWN hits a wall
        _, reward, terminated, truncated, info = env.step(action)
        assert cell(info) == (0, 1) and reward == 0.0 and not terminated and not truncated
    assert env.get_state().steps == 2  # blocked moves still take a step


def test_stepping_off_an_edge_enters_the_neighbour_on_the_opposite_edge(make):
    env, info = make(EDGES)
    env.step(RIGHT)
    _, _, _, _, info = env.step(RIGHT)
    assert cell(info) == (2, 1) and int(info["room"]) == 0
    _, _, _, _, info = env.step(RIGHT)
    assert int(info["room"]) == 1 and tuple(info["room_xy"]) == (1, 0) and cell(info) == (0, 1)
    _, _, _, _, info = env.step(LEFT)
    assert int(info["room"]) == 0 and cell(info) == (2, 1)


def test_entering_a_neighbour_whose_entry_cell_is_a_wall_is_no_move(make):
    env, _ = make(EDGES)
    env.step(RIGHT)
    _, _, _, _, info = env.step(UP)  # (1,0) is open, room above has a wall at (1,2)
    assert cell(info) == (1, 0)
    _, _, _, _, info = env.step(UP)
    assert int(info["room"]) == 0 and cell(info) == (1, 0)


def test_key_is_picked_up_by_stepping_on_it_and_vanishes(make):
    env, info = make("0 0 4 1\nSK00\n")
    assert int(info["keys_held"]) == 0 and not info["keys_collected"].any()
    _, _, _, _, info = env.step(RIGHT)
    assert int(info["keys_held"]) == 1 and info["keys_collected"].tolist() == [True] and cell(info) == (1, 0)
    env.step(RIGHT)
    _, _, _, _, info = env.step(LEFT)  # back on the key cell: nothing left to pick up
    assert int(info["keys_held"]) == 1


def test_door_blocks_without_key_and_consumes_one_key_and_vanishes(make):
    env, info = make("0 0 7 1\nSKD0D00\n")
    _, _, _, _, info = env.step(RIGHT)
    _, _, _, _, info = env.step(RIGHT)
    assert cell(info) == (2, 0) and int(info["keys_held"]) == 0
    assert info["doors_opened"].tolist() == [True, False]
    _, _, _, _, info = env.step(RIGHT)
    _, _, _, _, info = env.step(RIGHT)  # second door, no key left
    assert cell(info) == (3, 0) and info["doors_opened"].tolist() == [True, False]
    _, _, _, _, info = env.step(LEFT)  # the opened door cell is plain floor now
    assert cell(info) == (2, 0)
    _, _, _, _, info = env.step(RIGHT)
    assert cell(info) == (3, 0) and int(info["keys_held"]) == 0


def test_door_without_key_is_blocked(make):
    env, _ = make("0 0 3 1\nSD0\n")
    _, _, _, _, info = env.step(RIGHT)
    assert cell(info) == (0, 0) and not info["doors_opened"].any()


TRAP = "0 0 2 1\nS0\n\n1 0 4 1\n00T0\n"


def test_trap_with_one_life_terminates_without_moving(make):
    env, _ = make(TRAP)
    for _ in range(3):
        env.step(RIGHT)
    _, reward, terminated, _, info = env.step(RIGHT)
    assert terminated and reward == 0.0 and int(info["lives"]) == 0
    assert int(info["room"]) == 1 and cell(info) == (1, 0)


def test_trap_with_lives_left_puts_agent_back_where_it_entered_the_room(make):
    env, info = make(TRAP, lives=2)
    assert int(info["lives"]) == 2
    for _ in range(3):
        env.step(RIGHT)
    _, _, terminated, _, info = env.step(RIGHT)
    assert not terminated and int(info["lives"]) == 1
    assert int(info["room"]) == 1 and cell(info) == (0, 0)
    env.step(RIGHT)
    _, _, terminated, _, info = env.step(RIGHT)
    assert terminated and int(info["lives"]) == 0


def test_goal_room_entry_gives_reward_one_and_terminates(make):
    env, _ = make("0 0 2 1\nS0\n\n1 0 2 1\nG\n")
    _, reward, terminated, _, _ = env.step(RIGHT)
    assert reward == 0.0 and not terminated
    _, reward, terminated, truncated, info = env.step(RIGHT)
    assert reward == 1.0 and terminated and not truncated and int(info["room"]) == env.goal_room == 1
    _, reward, terminated, _, _ = env.step(LEFT)  # stepping a finished episode changes nothing
    assert reward == 0.0 and terminated


def test_max_steps_truncates(make):
    env, _ = make("0 0 2 1\nS0\n", max_steps=3)
    flags = [env.step(LEFT)[3] for _ in range(3)]
    assert flags == [False, False, True]
    env.reset()
    assert not env.step(LEFT)[3]


def test_no_step_limit_without_max_steps(make):
    env, _ = make("0 0 2 1\nS0\n", max_steps=None)
    assert not any(env.step(LEFT)[3] for _ in range(20_000))


def test_missing_bottom_rows_are_unreachable(make):
    env, _ = make("0 0 3 3\n1S1\n")
    _, _, _, _, info = env.step(DOWN)
    assert cell(info) == (1, 0)


@pytest.mark.parametrize("bad", [4, -1, 1.5, "1", None, [1, 2]])
def test_invalid_actions_raise(make, bad):
    env, _ = make("0 0 2 1\nS0\n")
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_numpy_actions_are_accepted(make):
    env, _ = make("0 0 2 1\nS0\n")
    _, _, _, _, info = env.step(np.int64(RIGHT))
    assert cell(info) == (1, 0)
    _, _, _, _, info = env.step(np.array(LEFT))
    assert cell(info) == (0, 0)


def sticky_run(make, p, seed, steps=400):
    """Always asks for the opposite of the last executed move, so a repeat means 'sticky'."""
    width = 2 * steps + 1
    text = f"0 0 {width} 1\n" + "0" * steps + "S" + "0" * steps + "\n"
    env, info = make(text, repeat_action_probability=p)
    env.reset(seed=seed)
    executed, x, last = [], steps, LEFT
    for _ in range(steps):
        _, _, _, _, info = env.step(RIGHT if last == LEFT else LEFT)
        new_x = int(info["cell"][0])
        last = RIGHT if new_x > x else LEFT
        executed.append(last)
        x = new_x
    return executed


def test_sticky_actions_repeat_the_previous_action_with_probability_p(make):
    plain = sticky_run(make, 0.0, 0)
    assert plain == [RIGHT if t % 2 == 0 else LEFT for t in range(400)]
    sticky = sticky_run(make, 0.5, 0)
    repeats = np.mean([a == b for a, b in zip(sticky[1:], sticky[:-1])])
    assert 0.4 < repeats < 0.6
    assert 0.15 < np.mean([a == b for a, b in zip(*(lambda r: (r[1:], r[:-1]))(sticky_run(make, 0.25, 2)))]) < 0.35
    assert sticky == sticky_run(make, 0.5, 0)
    assert sticky != sticky_run(make, 0.5, 1)


TWO_SIZES = "0 0 4 2\nSK00\n1110\n\n0 1 3 3\n101\n000\n111\n"


def test_grid_observation_planes(make):
    env, _ = make(TWO_SIZES, lives=3)
    obs, _ = env.reset()
    assert obs.shape == (6, 3, 4) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
    assert obs[4, 0, 0] == 1 and obs[4].sum() == 1  # agent
    assert obs[1, 0, 1] == 1  # key
    assert obs[0, 2].all()  # padding row of the smaller room is wall
    assert obs[5, 0].sum() == 0 and obs[5, -1].sum() == 3  # no keys, 3 lives
    obs, *_ = env.step(RIGHT)
    assert obs[1].sum() == 0 and obs[5, 0].sum() == 1
    obs[0, 0, 0] = 7  # observations are fresh, writable copies: the cache is not touched
    env.step(LEFT)
    assert env.step(RIGHT)[0][0, 0, 0] == 0


def test_pixel_observation_and_status_strip(make):
    env, _ = make(TWO_SIZES, obs_mode="pixels", lives=2)
    obs0, _ = env.reset()
    assert obs0.shape == (84, 84) and obs0.dtype == np.uint8 and env.observation_space.contains(obs0)
    obs1, *_ = env.step(RIGHT)  # pick up the key
    strip = slice(0, 84 * 10 // 30)  # the 10 px strip of a 30 px high screen
    left = slice(0, 84 // 4)
    assert obs1[strip, left].astype(int).sum() > obs0[strip, left].astype(int).sum() + 100
    right = slice(84 // 2, 84)
    assert np.array_equal(obs1[strip, right], obs0[strip, right])  # lives part unchanged
    assert not np.array_equal(obs0[strip.stop:], obs1[strip.stop:])  # agent moved, key gone


def test_rgb_render(make):
    env, _ = make(TWO_SIZES, render_mode="rgb_array")
    frame = env.render()
    assert frame.shape == (30, 40, 3) and frame.dtype == np.uint8
    assert tuple(frame[15, 5]) == (255, 255, 255)  # agent at cell (0,0) below the strip
    assert GridWorldEnv(env.map_file).render() is None


def test_info_contract_at_reset_and_step(make):
    env, info = make(TWO_SIZES)
    expected = {"room", "room_xy", "cell", "sector", "keys_held", "keys_collected", "doors_opened", "lives"}
    assert set(info) == expected
    for key in ("room", "sector", "keys_held", "lives", "room_xy", "cell"):
        assert np.asarray(info[key]).dtype == np.int64, key
    assert info["keys_collected"].dtype == np.bool_ and info["keys_collected"].shape == (1,)
    assert info["doors_opened"].shape == (0,) and int(info["sector"]) == -1
    _, _, _, _, info = env.step(RIGHT)
    current = env.current_info()
    assert set(current) == expected
    for key in expected:
        assert np.array_equal(current[key], info[key])


def test_sectors_in_info_and_metadata(make):
    sectors = "0 0 4 2\naabb\n|||b\n\n0 1 3 3\n|c|\nccc\n|||\n"
    env, info = make(TWO_SIZES, sectors)
    assert env.num_sectors_per_room == [2, 1] and env.max_sectors == 2
    assert env.sector_cells(0, 1) == {(2, 0), (3, 0), (3, 1)}
    assert int(info["sector"]) == 0
    for action in (RIGHT, RIGHT):
        _, _, _, _, info = env.step(action)
    assert int(info["sector"]) == 1 and cell(info) in env.sector_cells(0, int(info["sector"]))
    with pytest.raises(ValueError, match="sectors"):
        env.sector_cells(1, 1)


def test_metadata(make):
    env, _ = make(TWO_SIZES + "\n1 0 2 1\nG\n")
    assert env.num_rooms == 3 and env.rooms == [(0, 0), (0, 1), (1, 0)]
    assert env.goal_room == 2 and env.keys == [(0, 1, 0)] and env.doors == []
    assert env.num_sectors_per_room == [1, 1, 1] and env.max_sectors == 1
    assert (3, 1) in env.sector_cells(0, 0) and (0, 1) not in env.sector_cells(0, 0)
    assert env.room_index((0, 1)) == 1


def test_get_state_set_state_and_transition(make):
    env, _ = make(TRAP, lives=2, repeat_action_probability=0.0)
    env.step(RIGHT)
    snapshot = env.get_state()
    assert pickle.loads(pickle.dumps(snapshot)) == snapshot
    obs_a, _, _, _, info_a = env.step(RIGHT)
    after = env.get_state()
    env.set_state(snapshot)
    assert env.get_state() == snapshot and cell(env.current_info()) == (1, 0)
    obs_b, _, _, _, info_b = env.step(RIGHT)
    assert np.array_equal(obs_a, obs_b) and env.get_state() == after
    env.set_state(after)
    seen = env.current_observation()
    assert np.array_equal(seen, obs_a)  # the observation of a restored state, without a step
    seen[...] = 0  # a fresh array: writing to it leaves the env's next observation intact
    assert np.array_equal(env.current_observation(), obs_a)
    env.set_state(snapshot)
    predicted, reward, terminated = env.transition(snapshot, RIGHT)
    assert predicted == after and reward == 0.0 and not terminated
    assert env.get_state() == snapshot  # transition has no side effects
    assert predicted.steps == snapshot.steps + 1 and predicted.last_action == RIGHT
    with pytest.raises(ValueError, match="room"):
        env.set_state(snapshot._replace(room=9))
    with pytest.raises(ValueError):
        env.set_state((1, 2))


def test_set_state_restores_a_terminal_state(make):
    env, _ = make("0 0 2 1\nS0\n\n1 0 2 1\nG\n")
    env.step(RIGHT)
    env.step(RIGHT)
    done = env.get_state()
    env.reset()
    env.set_state(done)
    assert env.step(LEFT)[2]


def test_gym_make_ids_accept_kwargs():
    env = gym.make("daqn/ToyMR-v0", obs_mode="pixels", lives=3, max_steps=7, repeat_action_probability=0.1)
    obs, info = env.reset(seed=3)
    assert obs.shape == (84, 84) and int(info["lives"]) == 3 and int(info["sector"]) >= 0
    assert env.unwrapped.max_steps == 7 and env.unwrapped.num_rooms == 24
    env = gym.make("daqn/FourRooms-v0")
    obs, info = env.reset()
    assert obs.shape == (6, 10, 10) and int(info["sector"]) == -1 and env.unwrapped.num_rooms == 4


@pytest.mark.parametrize(
    "kwargs, fragment",
    [({"obs_mode": "rgb"}, "obs_mode"), ({"lives": 0}, "lives"), ({"max_steps": 0}, "max_steps"),
     ({"repeat_action_probability": 1.0}, "repeat_action_probability"), ({"render_mode": "human"}, "render_mode")],
)
def test_bad_constructor_arguments(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        GridWorldEnv(**kwargs)


def test_random_walk_on_toy_mr_keeps_info_obs_and_transition_consistent():
    env = gym.make("daqn/ToyMR-v0", lives=5).unwrapped
    obs, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    rooms_seen = set()
    for _ in range(1500):
        state = env.get_state()
        action = int(rng.integers(4))
        predicted, p_reward, p_terminated = env.transition(state, action)
        obs, reward, terminated, truncated, info = env.step(action)
        assert env.get_state() == predicted and reward == p_reward and terminated == p_terminated
        room, (x, y) = int(info["room"]), info["cell"].tolist()
        rooms_seen.add(room)
        assert tuple(info["room_xy"]) == env.rooms[room]
        assert (x, y) in env.sector_cells(room, int(info["sector"]))
        assert obs[4, y, x] == 1 and obs[4].sum() == 1
        assert obs[5, -1].sum() == int(info["lives"])
        if terminated or truncated:
            obs, info = env.reset()
    assert len(rooms_seen) >= 2


def test_goal_room_frames(make):
    env, _ = make("0 0 2 1\nS0\n\n1 0 2 1\nG\n", obs_mode="pixels", render_mode="rgb_array")
    env.step(RIGHT)
    obs, *_ = env.step(RIGHT)
    assert obs.shape == (84, 84) and (obs[44:] > 0).all() and (obs[:40, :40] == 0).all()  # no keys; teal room, white agent
    assert tuple(env.render()[15, 15]) == (0, 128, 128)
