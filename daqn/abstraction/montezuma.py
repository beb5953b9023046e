"""Montezuma's Revenge projection F from the Atari RAM (paper, "Montezuma's Revenge Atari 2600").

The paper's 12 attributes are: the agent's location (room, sector of a 3x3 grid per
room), one boolean per key (4) and per door (6), and the number of keys held. The
location is stored as two vector entries (``room``, ``sector``), so the vector has 13
entries. Every address below was checked against the running game (see ``docs/atari.md``).

Falling, jumping and dying: the paper forbids sector changes while the agent falls so a
sector is never "entered" just before the fall kills the agent. A jump is frozen too: the
arc of a jump off a ledge crosses into the next column before the fall timer starts, so
without it "sector 3" of room 1 was mostly the air over the gap left of the first ledge
(a 20% "success" for the option towards it, every one of them a death). The abstract
state moves where the agent lands. The projection stays a pure function: it reads the RAM
snapshot ``ram_stable`` that the Atari wrapper keeps (the RAM at the last agent step
where :meth:`MontezumaProjection.is_stable` held), falling back to ``ram``.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from torchrl.data import Unbounded

from daqn.abstraction.projection import Projection
from daqn.abstraction.spec import AbstractionSpec, Attribute

__all__ = ["MontezumaProjection", "MR_KEYS", "MR_DOORS", "MR_NUM_ROOMS"]

MR_NUM_ROOMS = 24  # rooms 0..23 of level 1 (ram[3])

# RAM addresses (verified in docs/atari.md)
ROOM = 3
X = 42
Y = 43
STATE = 53          # 8 walking/standing, 10 moving on a ladder/rope, 0 still on a ladder, 22 dying
SPRITE = 54         # 0 walking, 1 ladder, 6 death sprite
DEATH_TIMER = 55    # counts 12 -> 0 during the death animation
FALL_TIMER = 88     # frames spent falling, 0 when not falling
INVENTORY = 65      # bits 1..4: one set bit per key held (verified for 1 to 4 keys)
OBJECTS = 67        # object bits of each room: ram[67 + byte] bit `bit`; set = present
DYING_STATE = 22
JUMPING_STATE = 6  # ram[53] for the whole arc of a jump (8 standing, 4 on a rope, 18 on a conveyor)
DEATH_SPRITE = 6
KEY_BITS_MASK = 0b0001_1110

#: (name, room, byte, bit) of the 4 keys; bit set = key still lying in the room.
MR_KEYS = (("key_room1", 1, 0, 0), ("key_room7", 7, 3, 0), ("key_room8", 8, 4, 4), ("key_room14", 14, 7, 4))
#: (name, room, byte, bit) of the 6 doors; bit set = door still locked.
MR_DOORS = (
    ("door_room1_right", 1, 0, 2), ("door_room1_left", 1, 0, 3),
    ("door_room5_right", 5, 2, 2), ("door_room5_left", 5, 2, 3),
    ("door_room17_right", 17, 8, 2), ("door_room17_left", 17, 8, 3),
)

# Room coordinate box used for the 3x3 sector grid: x in [0, 153), y in [148, 256)
# (y grows upwards: the floor of room 1 is 148, the starting ledge 235).
X_LOW, X_HIGH = 0, 153
Y_LOW, Y_HIGH = 148, 256
GRID = 3


def mr_sector(x: int, y: int, grid: int = GRID) -> int:
    """Sector index ``row * grid + col`` with row 0 at the TOP of the screen and col 0 at the left.

    Coordinates outside the box are clamped to the border sector (the agent can be a few
    pixels out while entering a room).
    """
    col = (min(max(int(x), X_LOW), X_HIGH - 1) - X_LOW) * grid // (X_HIGH - X_LOW)
    row = (Y_HIGH - 1 - min(max(int(y), Y_LOW), Y_HIGH - 1)) * grid // (Y_HIGH - Y_LOW)
    return row * grid + col


class MontezumaProjection(Projection):
    """F for Atari MR: ``[room, sector, keys_held, 4 key-collected, 6 door-unlocked]``.

    Predicates (functions of the abstract state alone, "near" = in the object's room):
    ``near_uncollected_<key>`` (4), ``near_locked_<door>_with_key`` (6),
    ``near_unlocked_<door>`` (6).

    Example:
        >>> import numpy as np
        >>> ram = np.zeros(128, np.uint8); ram[3], ram[42], ram[43] = 1, 77, 235
        >>> ram[67] = 0b1101  # room-1 key present, both room-1 doors locked
        >>> p = MontezumaProjection()
        >>> p.spec.describe(p.project({"ram": ram})[0])[:30]
        'room=1 sector=1 keys_held=0 ke'
    """

    def __init__(self):
        attrs = [Attribute("room", MR_NUM_ROOMS), Attribute("sector", GRID * GRID), Attribute("keys_held", 5, counter=True)]
        attrs += [Attribute(name, 2) for name, *_ in MR_KEYS]
        attrs += [Attribute(name, 2) for name, *_ in MR_DOORS]
        preds = [f"near_uncollected_{n}" for n, *_ in MR_KEYS]
        preds += [f"near_locked_{n}_with_key" for n, *_ in MR_DOORS]
        preds += [f"near_unlocked_{n}" for n, *_ in MR_DOORS]
        self.spec = AbstractionSpec(attrs, preds)
        self.info_keys = {"ram_stable": Unbounded(shape=(128,), dtype=torch.uint8)}
        self._key_rooms = np.array([r for _, r, _, _ in MR_KEYS])
        self._door_rooms = np.array([r for _, r, _, _ in MR_DOORS])
        # (room, RAM address, bit) per key / door, for the per-step path on python ints
        self._keys = tuple((r, OBJECTS + byte, bit) for _, r, byte, bit in MR_KEYS)
        self._doors = tuple((r, OBJECTS + byte, bit) for _, r, byte, bit in MR_DOORS)

    @staticmethod
    def is_stable(ram: np.ndarray) -> bool:
        """False while the agent jumps, falls or dies: the abstract state must not change then."""
        item = ram.item if isinstance(ram, np.ndarray) else ram.__getitem__  # python ints: cheaper tests
        state = item(STATE)
        return bool(item(FALL_TIMER) == 0 and item(DEATH_TIMER) == 0
                    and state != DYING_STATE and state != JUMPING_STATE and item(SPRITE) != DEATH_SPRITE)

    def project(self, info: Mapping[str, np.ndarray]) -> tuple:
        ram = info["ram_stable"] if "ram_stable" in info else info["ram"]
        ram = np.asarray(ram)
        if ram.shape != (128,):
            raise ValueError(f"MontezumaProjection: ram must have shape (128,), got {ram.shape}")
        r = ram.tolist()  # python ints: ~10x cheaper to index and test than numpy scalars
        room = int(r[ROOM])
        if not 0 <= room < MR_NUM_ROOMS:
            raise ValueError(f"MontezumaProjection: ram[{ROOM}] room {room} outside 0..{MR_NUM_ROOMS - 1}")
        keys_held = bin(int(r[INVENTORY]) & KEY_BITS_MASK).count("1")
        collected = [int(not (r[a] >> bit) & 1) for _, a, bit in self._keys]
        unlocked = [int(not (r[a] >> bit) & 1) for _, a, bit in self._doors]
        abstract = np.array([room, mr_sector(r[X], r[Y]), keys_held, *collected, *unlocked], dtype=np.int64)
        # predicates(abstract), on the python values
        has_key = keys_held > 0
        preds = [kr == room and not c for (kr, _, _), c in zip(self._keys, collected)]
        preds += [dr == room and not u and has_key for (dr, _, _), u in zip(self._doors, unlocked)]
        preds += [dr == room and bool(u) for (dr, _, _), u in zip(self._doors, unlocked)]
        return abstract, np.array(preds, dtype=bool)

    def predicates(self, abstract) -> np.ndarray:
        """Predicates from the abstract state alone (so the planner can use hypothetical states)."""
        a = np.asarray(abstract, dtype=np.int64)
        room, keys_held = a[0], a[2]
        collected, unlocked = a[3:7].astype(bool), a[7:13].astype(bool)
        in_key_room = self._key_rooms == room
        in_door_room = self._door_rooms == room
        return np.concatenate([
            in_key_room & ~collected,
            in_door_room & ~unlocked & (keys_held > 0),
            in_door_room & unlocked,
        ])
