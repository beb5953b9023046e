"""AbstractStateTransform on the real grid env: known moves, batched envs, domain errors."""
import numpy as np
import pytest
import torch
from torchrl.data import Unbounded
from torchrl.envs import GymEnv, SerialEnv, TransformedEnv
from torchrl.envs.gym_like import default_info_dict_reader
from torchrl.envs.utils import check_env_specs

import daqn  # noqa: F401  (registers the grid worlds)
from daqn.abstraction import AbstractStateTransform, AbstractionSpec, GridWorldProjection, Projection
from daqn.envs.factory import make_env

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3


@pytest.fixture(scope="module")
def env():
    return make_env("four_rooms", seed=0)


def _grid(env):
    return env.base_env._env.unwrapped


def _teleport(env, room, x, y, **fields):
    """Put the agent somewhere; returns a root tensordict whose abstract matches the new state."""
    td = env.reset()
    grid = _grid(env)
    grid.set_state(grid.get_state()._replace(room=room, x=x, y=y, entry_x=x, entry_y=y, **fields))
    return td


def _step(env, td, action):
    td["action"] = torch.tensor(action)
    return env.step(td)["next"]


def _named(env, abstract):
    return dict(zip(env.abstraction.attributes, abstract.tolist()))


def test_reset_writes_start_state(env):
    td = env.reset()
    grid = _grid(env)
    assert td["abstract"].dtype == torch.int64 and td["abstract"].shape == (env.abstraction.num_attributes,)
    assert _named(env, td["abstract"]) == {"room": grid.grid_map.start_room, "keys_held": 0, "key_0": 0, "door_0": 0}
    assert td["predicates"].dtype == torch.bool and td["predicates"].shape == (env.abstraction.num_predicates,)


def test_stepping_into_next_room_changes_room(env):
    # four_rooms.txt: room 1 (2,1) cell (0,3) is open on the left edge; room 0's (9,3) too
    td = _teleport(env, room=1, x=0, y=3)
    nxt = _step(env, td, LEFT)
    assert _named(env, nxt["abstract"])["room"] == 0
    assert _grid(env).get_state().room == 0
    assert nxt["option_done"].item()  # left the start abstract state (explore option)
    nxt = _step(env, td, RIGHT)  # back into room 1
    assert _named(env, nxt["abstract"])["room"] == 1


def test_picking_key_and_opening_door(env):
    names = env.abstraction.predicate_names
    # the key is room 2's (5, 1); stand right of it
    td = _teleport(env, room=2, x=6, y=1)
    nxt = _step(env, td, DOWN)  # a wall: no move, the key is near
    pred = dict(zip(names, nxt["predicates"].tolist()))
    assert pred["near_key_0"] and not pred["near_locked_door_0_with_key"]
    nxt = _step(env, td, LEFT)
    a = _named(env, nxt["abstract"])
    assert (a["keys_held"], a["key_0"], a["room"]) == (1, 1, 2)
    assert not dict(zip(names, nxt["predicates"].tolist()))["near_key_0"]
    # the door is room 1's (1, 9); with the key, it is a locked door we can open
    td = _teleport(env, room=1, x=1, y=7, keys_held=1, collected=1)
    nxt = _step(env, td, DOWN)  # (1, 8)
    pred = dict(zip(names, nxt["predicates"].tolist()))
    assert pred["near_locked_door_0_with_key"] and not pred["near_unlocked_door_0"]
    nxt = _step(env, td, DOWN)  # onto the door: used up the key
    a = _named(env, nxt["abstract"])
    assert (a["keys_held"], a["key_0"], a["door_0"]) == (0, 1, 1)
    pred = dict(zip(names, nxt["predicates"].tolist()))
    assert pred["near_unlocked_door_0"] and not pred["near_locked_door_0_with_key"]


def test_transform_matches_projection_on_rollout(env):
    td = env.rollout(30, break_when_any_done=False)
    proj = env.projection
    for t in range(td.shape[0]):
        info = {k: td["next", k][t].numpy() for k in proj.info_keys}
        a, p = proj(info)
        assert td["next", "abstract"][t].tolist() == a.tolist()
        assert td["next", "predicates"][t].tolist() == p.tolist()


class RoomOnly(Projection):
    """A user projection over the ``room`` info key with a too-small domain on purpose."""

    def __init__(self, num_rooms):
        self.spec = AbstractionSpec([("room", num_rooms)], ["in_room_0"])
        self.info_keys = {"room": Unbounded((), dtype=torch.int64)}

    def project(self, info):
        room = int(info["room"])
        return np.array([room]), np.array([room == 0])


def _gym_with_room_reader():
    base = GymEnv("daqn/FourRooms-v0", categorical_action_encoding=True)
    base.set_info_dict_reader(default_info_dict_reader(["room"], spec={"room": Unbounded((), dtype=torch.int64)}))
    return base


def test_user_projection_on_any_torchrl_env():
    env = TransformedEnv(_gym_with_room_reader(), AbstractStateTransform(RoomOnly(4), abstract_key="abs"))
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "abs"].shape == (5, 1)


def test_out_of_domain_raises_naming_attribute_and_value():
    env = TransformedEnv(_gym_with_room_reader(), AbstractStateTransform(RoomOnly(1)))
    start_room = env.base_env._env.unwrapped.grid_map.start_room
    assert start_room >= 1
    with pytest.raises(ValueError, match=rf"RoomOnly.*'room' has value {start_room}, outside its domain 0..0"):
        env.reset()


def test_missing_info_keys_is_a_clear_error():
    base = GymEnv("daqn/FourRooms-v0", categorical_action_encoding=True)
    env = TransformedEnv(base, AbstractStateTransform(RoomOnly(4)))
    with pytest.raises(KeyError, match="true-state keys \\['room'\\] not found"):
        env.reset()


def test_transform_on_batched_serial_env():
    proj = GridWorldProjection(_gym_with_room_reader()._env)
    keys = {**proj.info_keys}

    def make():
        base = GymEnv("daqn/FourRooms-v0", categorical_action_encoding=True)
        base.set_info_dict_reader(default_info_dict_reader(list(keys), spec=keys))
        return base

    env = TransformedEnv(SerialEnv(2, make), AbstractStateTransform(proj))
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(10)
    assert td["next", "abstract"].shape == (2, 10, proj.spec.num_attributes)
    for b in range(2):
        for t in range(10):
            info = {k: td["next", k][b, t].numpy() for k in proj.info_keys}
            assert td["next", "abstract"][b, t].tolist() == proj(info)[0].tolist()
    env.close()


def test_offline_forward_on_stored_true_states(env):
    td = env.rollout(4)
    stored = td["next"].select(*env.projection.info_keys).clone()
    out = AbstractStateTransform(env.projection)(stored)
    assert torch.equal(out["abstract"], td["next", "abstract"])
