"""MR RAM projection checked on real game states (scripted moves, ALE cloneState/setRAM)."""
import numpy as np
import pytest
import torch

from daqn.abstraction.montezuma import MR_DOORS, MR_KEYS, MontezumaProjection, mr_sector
from daqn.envs.atari import make_atari_env, make_atari_gym_env
from daqn.envs.atari_scripts import (FIRE, LEFT, MR_FALL_TO_DEATH, MR_JUMP_OFF_LEDGE, MR_JUMP_TO_ROPE, MR_LADDER_DOWN,
                                    NOOP, RIGHT)


def run_script(env, actions):
    """Step the TorchRL env through ``actions``; return the list of ``next`` tensordicts."""
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = torch.tensor(a)
        td = env.step(td)
        out.append(td["next"].clone())
        td = env.step_mdp(td)
    return td, out


@pytest.fixture(scope="module")
def mr_env():
    return make_atari_env("montezuma", seed=0)


def test_spec_has_paper_attributes():
    spec = MontezumaProjection().spec
    # location (room, sector) + number of keys + 4 keys + 6 doors: the paper's 12 attributes
    assert spec.attributes[:3] == ["room", "sector", "keys_held"]
    assert spec.num_attributes == 13 and spec.sizes[1] == 9
    assert spec.num_predicates == 4 + 6 + 6


def test_start_room_and_ladder_changes_sector(mr_env):
    spec = mr_env.abstraction
    td = mr_env.reset()
    start = td["abstract"]
    assert int(td["room"]) == 1 and int(start[spec.index("room")]) == 1
    assert int(start[spec.index("sector")]) == 1  # top row, middle column
    assert start[2:].sum() == 0  # no keys held/collected, all doors locked
    preds = dict(zip(spec.predicate_names, td["predicates"].tolist()))
    assert preds["near_uncollected_key_room1"] and not preds["near_locked_door_room1_left_with_key"]
    _, steps = run_script(mr_env, MR_LADDER_DOWN)
    last = steps[-1]
    assert int(last["ram"][43]) == 192  # on the ledge below the ladder
    assert int(last["abstract"][1]) == 4  # middle row, middle column
    assert any(bool(s["option_done"]) for s in steps)  # leaving the start sector ends the option


def test_abstract_frozen_while_falling_and_dying(mr_env):
    _, steps = run_script(mr_env, MR_LADDER_DOWN + MR_FALL_TO_DEATH)
    proj = mr_env.projection
    lives = [int(s["lives"]) for s in steps]
    assert lives[0] == 6 and lives[-1] == 5
    lost = [i for i, s in enumerate(steps) if bool(s["life_lost"])]
    assert len(lost) == 1 and lives[lost[0]] == 5 and bool(steps[lost[0]]["option_done"])
    falling = [i for i, s in enumerate(steps) if int(s["ram"][88]) > 0]
    assert falling and falling[-1] + 1 == lost[0]
    frozen = steps[falling[0] - 1]["abstract"]
    # from the last stable step, through the fall and the whole death animation
    for s in steps[falling[0]:lost[0] + 10]:
        assert torch.equal(s["abstract"], frozen)
    # ... although the raw position is in the bottom row while falling
    raw = proj.project({"ram": steps[falling[-1]]["ram"].numpy()})[0]
    assert raw[1] == 7 and frozen[1] == 4
    # after the respawn the agent is back at the start sector
    assert int(steps[-1]["abstract"][0]) == 1 and int(steps[-1]["abstract"][1]) in (1, 4)


def test_jump_off_the_ledge_never_enters_the_sector_it_flies_over(mr_env):
    """The arc crosses x < 51 (sector 3) before the fall timer starts; the agent dies on the floor."""
    _, steps = run_script(mr_env, MR_LADDER_DOWN + MR_JUMP_OFF_LEDGE)
    proj = mr_env.projection
    after_ladder = steps[len(MR_LADDER_DOWN):]
    raw_sectors = [int(proj.project({"ram": s["ram"].numpy()})[0][1]) for s in after_ladder]
    assert 3 in raw_sectors  # the raw position flies over the left column
    assert any(bool(s["life_lost"]) for s in after_ladder)
    lost = next(i for i, s in enumerate(after_ladder) if bool(s["life_lost"]))
    assert {int(s["abstract"][1]) for s in after_ladder[:lost + 1]} == {4}  # the ledge, until the death


def test_jump_to_the_rope_enters_sector_5_on_the_rope(mr_env):
    _, steps = run_script(mr_env, MR_LADDER_DOWN + MR_JUMP_TO_ROPE)
    proj = mr_env.projection
    entered = next(i for i, s in enumerate(steps) if int(s["abstract"][1]) == 5)
    ram = steps[entered]["ram"]
    assert int(ram[53]) == 4 and int(ram[42]) == 109  # holding the rope, not in the air
    assert int(proj.project({"ram": steps[entered - 1]["ram"].numpy()})[0][1]) == 5  # the arc was there first
    assert all(not bool(s["life_lost"]) for s in steps)


def test_key_and_doors_bits_on_running_game():
    """Collect the room-1 key (agent placed under it with setRAM) and open both doors."""
    proj = MontezumaProjection()
    env = make_atari_gym_env("montezuma", noop_max=0)
    env.reset(seed=0)
    ale = env.ale
    ale.setRAM(42, 15)
    ale.setRAM(43, 192)
    for a in [NOOP] * 2 + [FIRE] + [NOOP] * 10:
        _, _, _, _, info = env.step(a)
    a, p = proj.project(info)
    spec = proj.spec
    names = dict(zip(spec.attributes, a.tolist()))
    assert names["keys_held"] == 1 and names["key_room1"] == 1
    assert sum(names[n] for n, *_ in MR_KEYS) == 1 and sum(names[n] for n, *_ in MR_DOORS) == 0
    preds = dict(zip(spec.predicate_names, p.tolist()))
    assert preds["near_locked_door_room1_left_with_key"] and preds["near_locked_door_room1_right_with_key"]
    assert not preds["near_uncollected_key_room1"]
    with_key = env.get_state()
    for door, start_x, action, next_room in [("door_room1_left", 40, LEFT, 0), ("door_room1_right", 115, RIGHT, 2)]:
        env.set_state(with_key)
        ale.setRAM(42, start_x)
        ale.setRAM(43, 235)
        rooms = []
        for _ in range(25):
            _, _, _, _, info = env.step(action)
            rooms.append(int(info["room"]))
        names = dict(zip(spec.attributes, proj.project({"ram": info["ram"]})[0].tolist()))
        opened = [n for n, *_ in MR_DOORS if names[n]]
        assert opened == [door] and names["keys_held"] == 0 and next_room in rooms


def _in_room(env, room, x, y, keys=0):
    """Put the agent into ``room`` at (x, y) (ram[3] is the room the game draws and runs)."""
    env.ale.setRAM(3, room)
    if keys:
        env.ale.setRAM(65, 0b10)  # one key in the inventory
    for _ in range(3):
        env.step(NOOP)
    env.ale.setRAM(42, x)
    env.ale.setRAM(43, y)


# (key, room, x, y): standing on the floor under the key, one jump collects it
KEYS_ELSEWHERE = [("key_room7", 7, 7, 235), ("key_room8", 8, 9, 235), ("key_room14", 14, 9, 235)]
# (door, room, x, y, action): walking into the door with a key in the inventory opens it
DOORS_ELSEWHERE = [("door_room5_left", 5, 0, 154, LEFT), ("door_room5_right", 5, 66, 154, RIGHT),
                   ("door_room17_left", 17, 16, 235, LEFT), ("door_room17_right", 17, 104, 235, RIGHT)]


@pytest.mark.parametrize("key, room, x, y", KEYS_ELSEWHERE)
def test_keys_of_other_rooms_are_collected_in_the_running_game(key, room, x, y):
    proj = MontezumaProjection()
    env = make_atari_gym_env("montezuma", noop_max=0)
    env.reset(seed=0)
    _in_room(env, room, x, y)
    _, _, _, _, info = env.step(NOOP)
    before = dict(zip(proj.spec.attributes, proj.project(info)[0].tolist()))
    assert before["room"] == room and before[key] == 0 and before["keys_held"] == 0
    for _ in range(20):
        _, _, _, _, info = env.step(FIRE)
    after = dict(zip(proj.spec.attributes, proj.project(info)[0].tolist()))
    assert after[key] == 1 and after["keys_held"] == 1
    assert [n for n, *_ in MR_KEYS if after[n]] == [key]


def test_each_further_key_sets_the_next_inventory_bit():
    """Holding 1, 2, 3 keys (ram[65] bits 1.., as the game sets them), one more key sets the next bit."""
    proj = MontezumaProjection()
    env = make_atari_gym_env("montezuma", noop_max=0)
    env.reset(seed=0)
    start = env.ale.cloneState()
    for held in (1, 2, 3):
        env.ale.restoreState(start)
        _in_room(env, 7, 7, 235)
        env.ale.setRAM(65, ((1 << held) - 1) << 1)
        for _ in range(20):
            _, _, _, _, info = env.step(FIRE)
        assert int(info["ram"][65]) == ((1 << (held + 1)) - 1) << 1
        after = dict(zip(proj.spec.attributes, proj.project(info)[0].tolist()))
        assert after["keys_held"] == held + 1 and after["key_room7"] == 1


@pytest.mark.parametrize("door, room, x, y, action", DOORS_ELSEWHERE)
def test_doors_of_other_rooms_open_in_the_running_game(door, room, x, y, action):
    proj = MontezumaProjection()
    env = make_atari_gym_env("montezuma", noop_max=0)
    env.reset(seed=0)
    _in_room(env, room, x, y, keys=1)
    for _ in range(30):
        _, _, _, _, info = env.step(action)
    after = dict(zip(proj.spec.attributes, proj.project({"ram": info["ram"]})[0].tolist()))
    assert [n for n, *_ in MR_DOORS if after[n]] == [door] and after["keys_held"] == 0


def test_sector_grid_and_bad_input():
    assert mr_sector(0, 255) == 0 and mr_sector(152, 148) == 8 and mr_sector(77, 192) == 4
    proj = MontezumaProjection()
    with pytest.raises(ValueError, match="shape"):
        proj.project({"ram": np.zeros(64, np.uint8)})
    ram = np.zeros(128, np.uint8)
    ram[3] = 30
    with pytest.raises(ValueError, match="room 30"):
        proj.project({"ram": ram})


def test_predicates_from_abstract_state_alone():
    proj = MontezumaProjection()
    spec = proj.spec
    s = spec.encode({**{n: 0 for n in spec.attributes}, "room": 5, "keys_held": 1, "door_room5_left": 1})
    preds = dict(zip(spec.predicate_names, proj.predicates(s.numpy()).tolist()))
    assert preds["near_unlocked_door_room5_left"] and preds["near_locked_door_room5_right_with_key"]
    assert not preds["near_locked_door_room5_left_with_key"] and not preds["near_uncollected_key_room1"]
