"""Venture projection F from the Atari RAM (paper, "Venture Atari 2600").

The paper's 9 attributes are: the agent's location (room, sector), one ``locked``
boolean per room (4) and one ``item collected`` boolean per room (4). The location is
stored as two vector entries (``room``, ``sector``), so the vector has 10 entries.
Sectors: a 4x4 grid in the hallway (rooms 8 and 9) and a 3x3 grid inside a room;
``sector`` therefore takes 16 values (in-room sectors use 0..8).

The game only shows whether the item of the *current* room is collected (bit 7 of
``ram[18]``); a room whose item was collected locks when the agent leaves it, so
``item_i = locked_i or (room == i and ram[18] bit 7)``.

Dying: the abstract state must not change while the agent dies. The projection stays
pure: it reads ``ram_stable`` (kept by the Atari wrapper: the RAM at the last agent step
where :meth:`VentureProjection.is_stable` held), falling back to ``ram``.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from torchrl.data import Unbounded

from daqn.abstraction.projection import Projection
from daqn.abstraction.spec import AbstractionSpec, Attribute

__all__ = ["VentureProjection", "VENTURE_HALLWAYS", "venture_sector"]

VENTURE_NUM_ROOMS = 10         # rooms 0..3 (level 1), 4..7 (level 2), hallways 8, 9
VENTURE_HALLWAYS = (8, 9)
NUM_ITEM_ROOMS = 4

# RAM addresses (verified in docs/atari.md)
ROOM = 90
HALL_X, HALL_Y = 85, 26
ROOM_X, ROOM_Y = 79, 20
LOCKED = 17                    # bit i set = room i locked
ITEM = 18                      # bit 7 set = item of the current room collected
ITEM_BIT = 7
STATUS = 77                    # 255 playing, 0 pause (start / room entry / respawn), 1 dying
DYING = 1

# Coordinate box of both the hallway and a room: x in [0, 160), y in [0, 80); screen row = 2*y + 25.
X_HIGH, Y_HIGH = 160, 80
HALL_GRID, ROOM_GRID = 4, 3


def venture_sector(x: int, y: int, grid: int) -> int:
    """Sector ``row * grid + col`` (row 0 = top, col 0 = left) of a point in the 160x80 box.

    ``y`` above 200 is a wrapped-around negative value (top border) and maps to row 0.
    """
    x, y = int(x), int(y)
    if y > 200:
        y = 0
    col = min(max(x, 0), X_HIGH - 1) * grid // X_HIGH
    row = min(max(y, 0), Y_HIGH - 1) * grid // Y_HIGH
    return row * grid + col


class VentureProjection(Projection):
    """F for Atari Venture: ``[room, sector, locked_0..3, item_0..3]``.

    Predicates (functions of the abstract state): ``in_hallway`` and
    ``in_room_with_item_<i>`` (the agent is in room ``i`` and its item is still there).

    Example:
        >>> import numpy as np
        >>> ram = np.zeros(128, np.uint8); ram[90], ram[85], ram[26] = 8, 68, 76
        >>> p = VentureProjection()
        >>> p.spec.describe(p.project({"ram": ram})[0])
        'room=8 sector=13 locked_0=0 locked_1=0 locked_2=0 locked_3=0 item_0=0 item_1=0 item_2=0 item_3=0'
    """

    def __init__(self):
        attrs = [Attribute("room", VENTURE_NUM_ROOMS), Attribute("sector", HALL_GRID * HALL_GRID)]
        attrs += [Attribute(f"locked_{i}", 2) for i in range(NUM_ITEM_ROOMS)]
        attrs += [Attribute(f"item_{i}", 2) for i in range(NUM_ITEM_ROOMS)]
        preds = ["in_hallway"] + [f"in_room_with_item_{i}" for i in range(NUM_ITEM_ROOMS)]
        self.spec = AbstractionSpec(attrs, preds)
        self.info_keys = {"ram_stable": Unbounded(shape=(128,), dtype=torch.uint8)}

    @staticmethod
    def is_stable(ram: np.ndarray) -> bool:
        """False while the death animation runs (``ram[77] == 1``)."""
        return bool(ram[STATUS] != DYING)

    def project(self, info: Mapping[str, np.ndarray]) -> tuple:
        ram = np.asarray(info["ram_stable"] if "ram_stable" in info else info["ram"])
        if ram.shape != (128,):
            raise ValueError(f"VentureProjection: ram must have shape (128,), got {ram.shape}")
        ram = ram.tolist()  # python ints: much cheaper to index than numpy scalars
        room = int(ram[ROOM])
        if not 0 <= room < VENTURE_NUM_ROOMS:
            raise ValueError(f"VentureProjection: ram[{ROOM}] room {room} outside 0..{VENTURE_NUM_ROOMS - 1}")
        if room in VENTURE_HALLWAYS:
            sector = venture_sector(ram[HALL_X], ram[HALL_Y], HALL_GRID)
        else:
            sector = venture_sector(ram[ROOM_X], ram[ROOM_Y], ROOM_GRID)
        locked = [(int(ram[LOCKED]) >> i) & 1 for i in range(NUM_ITEM_ROOMS)]
        here = (int(ram[ITEM]) >> ITEM_BIT) & 1
        # level-2 rooms 4..7 reuse the locked bits 0..3 of their own level
        room_slot = room % NUM_ITEM_ROOMS if room not in VENTURE_HALLWAYS else -1
        items = [int(locked[i] or (room_slot == i and here)) for i in range(NUM_ITEM_ROOMS)]
        abstract = np.array([room, sector, *locked, *items], dtype=np.int64)
        return abstract, self.predicates(abstract)

    def predicates(self, abstract) -> np.ndarray:
        a = np.asarray(abstract, dtype=np.int64)
        room = int(a[0])
        in_hall = room in VENTURE_HALLWAYS
        items = a[6:10].astype(bool)
        slot = -1 if in_hall else room % NUM_ITEM_ROOMS
        return np.array([in_hall] + [slot == i and not items[i] for i in range(NUM_ITEM_ROOMS)], dtype=bool)
