"""Venture RAM projection checked on real game states reached by a scripted walk."""
import numpy as np
import pytest
import torch

from daqn.abstraction.venture import VentureProjection, venture_sector
from daqn.envs.atari import make_atari_env, make_atari_gym_env
from daqn.envs.atari_scripts import VENTURE_ENTER_ROOM1, VENTURE_WAIT_FOR_DEATH


def walk(gym_env, actions):
    return [gym_env.step(a)[4] for a in actions]


def test_spec_has_paper_attributes():
    spec = VentureProjection().spec
    # location (room, sector) + 4 locked + 4 items: the paper's 9 attributes
    assert spec.attributes == ["room", "sector"] + [f"locked_{i}" for i in range(4)] + [f"item_{i}" for i in range(4)]
    assert spec.sizes[:2] == [10, 16]


def test_start_in_hallway_then_room1_on_3x3_grid():
    env = make_atari_env("venture", seed=0, noop_max=0)
    td = env.reset()
    spec = env.abstraction
    assert int(td["room"]) == 8
    assert td["abstract"].tolist() == [8, 13] + [0] * 8  # hallway 4x4: column 1, bottom row
    preds = dict(zip(spec.predicate_names, td["predicates"].tolist()))
    assert preds["in_hallway"] and not any(preds[f"in_room_with_item_{i}"] for i in range(4))
    rooms, sectors, done = [], [], []
    for a in VENTURE_ENTER_ROOM1:
        td["action"] = torch.tensor(a)
        td = env.step(td)
        rooms.append(int(td["next", "room"]))
        sectors.append(int(td["next", "abstract"][1]))
        done.append(bool(td["next", "option_done"]))
        td = env.step_mdp(td)
    entered = rooms.index(1)
    assert set(rooms[:entered]) == {8} and set(rooms[entered:]) == {1}
    assert all(s < 9 for s in sectors[entered:])  # in-room 3x3 grid
    assert done[entered]  # entering a room ends the option
    assert bool(td["predicates"][spec.predicate_names.index("in_room_with_item_1")])


def test_abstract_frozen_while_dying():
    env = make_atari_gym_env("venture", noop_max=0, stable_fn=VentureProjection.is_stable)
    env.reset(seed=0)
    proj = VentureProjection()
    infos = walk(env, VENTURE_ENTER_ROOM1 + VENTURE_WAIT_FOR_DEATH)
    dying = [i for i, info in enumerate(infos) if info["ram"][77] == 1]
    assert dying, "the room monster should kill the waiting agent"
    lost = [i for i, info in enumerate(infos) if info["life_lost"][0]]
    assert lost == [dying[-1] + 1] and infos[lost[0]]["lives"] == infos[0]["lives"] - 1
    before = infos[dying[0] - 1]
    for info in infos[dying[0]:dying[-1] + 1]:
        assert np.array_equal(info["ram_stable"], before["ram"])  # RAM snapshot frozen
        assert np.array_equal(proj.project(info)[0], proj.project(before)[0])
    # respawn: back in the hallway at the start sector
    assert proj.project(infos[lost[0]])[0][:2].tolist() == [8, 13]


def test_locked_bit_blocks_room_entry():
    """ram[17] bit 1 set: the same walk no longer enters room 1; locked_1 and item_1 read 1."""
    env = make_atari_gym_env("venture", noop_max=0)
    env.reset(seed=0)
    walk(env, VENTURE_ENTER_ROOM1[:25])  # the game clears ram[17] during the start pause
    env.ale.setRAM(17, 0b10)
    infos = walk(env, VENTURE_ENTER_ROOM1[25:])
    assert all(int(info["room"]) == 8 for info in infos)
    abstract = VentureProjection().project(infos[-1])[0]
    spec = VentureProjection().spec
    assert abstract[spec.index("locked_1")] == 1 and abstract[spec.index("item_1")] == 1
    assert abstract[spec.index("locked_0")] == 0


# hallway positions (ram[85], ram[26]) at the doors of rooms 3, 2 and 0
HALLWAY_DOORS = {3: (24, 18), 2: (92, 9), 0: (112, 45)}


@pytest.mark.parametrize("room", sorted(HALLWAY_DOORS))
def test_locked_bits_of_the_other_rooms(room):
    """ram[17] bit i is room i's lock: placed at the door, the agent enters unless that bit is set."""
    proj = VentureProjection()
    env = make_atari_gym_env("venture", noop_max=0)
    env.reset(seed=0)
    walk(env, [0] * 70)  # past the start pause, which clears ram[17]
    start = env.ale.cloneState()
    for locked in (False, True):
        env.ale.restoreState(start)
        if locked:
            env.ale.setRAM(17, 1 << room)
        env.ale.setRAM(85, HALLWAY_DOORS[room][0])
        env.ale.setRAM(26, HALLWAY_DOORS[room][1])
        infos = walk(env, [4] * 40)  # LEFT into the door
        entered = any(int(info["room"]) == room for info in infos)
        assert entered != locked
        abstract = proj.project(infos[0])[0]
        assert abstract[proj.spec.index(f"locked_{room}")] == int(locked)


def test_sector_grid_and_bad_input():
    assert venture_sector(0, 0, 4) == 0 and venture_sector(159, 79, 4) == 15
    assert venture_sector(130, 60, 3) == 8 and venture_sector(5, 250, 3) == 0  # wrapped y is the top row
    with pytest.raises(ValueError, match="shape"):
        VentureProjection().project({"ram": np.zeros(3, np.uint8)})
    ram = np.zeros(128, np.uint8)
    ram[90] = 12
    with pytest.raises(ValueError, match="room 12"):
        VentureProjection().project({"ram": ram})


def test_item_pickup_then_room_locks_on_leaving():
    """Place the agent on room 1's item (setRAM), walk out, then enter room 0 from the hallway."""
    from daqn.envs.atari_scripts import DOWNRIGHT, NOOP

    proj = VentureProjection()
    spec = proj.spec
    env = make_atari_gym_env("venture", noop_max=0, stable_fn=VentureProjection.is_stable)
    env.reset(seed=0)
    walk(env, VENTURE_ENTER_ROOM1 + [NOOP] * 17)  # inside room 1, entry pause over
    ale = env.ale
    ale.setRAM(79, 23)
    ale.setRAM(20, 40)
    _, reward, _, _, info = env.step(NOOP)
    assert reward == 200 and info["ram"][18] >> 7 == 1
    a = dict(zip(spec.attributes, proj.project(info)[0].tolist()))
    assert a["room"] == 1 and a["item_1"] == 1 and a["locked_1"] == 0
    ale.setRAM(79, 130)
    ale.setRAM(20, 60)  # the door the agent came in by
    info = walk(env, [DOWNRIGHT])[-1]
    a = dict(zip(spec.attributes, proj.project(info)[0].tolist()))
    assert a["room"] == 8 and a["locked_1"] == 1 and a["item_1"] == 1
    walk(env, [NOOP] * 18)  # hallway entry pause
    ale.setRAM(85, 112)
    ale.setRAM(26, 45)  # at room 0's door
    info = walk(env, [NOOP])[-1]
    a = dict(zip(spec.attributes, proj.project(info)[0].tolist()))
    assert a["room"] == 0 and info["ram"][18] == 0  # the item bit is per room
    assert a["item_0"] == 0 and a["item_1"] == 1 and a["locked_1"] == 1
