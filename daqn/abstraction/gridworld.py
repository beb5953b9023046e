"""Projection F for the project's grid worlds (Four Rooms, Toy Montezuma's Revenge).

Attributes, in order: ``room``, ``sector`` (only with a sector file),
``keys_held``, ``key_0..key_{K-1}`` (1 = collected), ``door_0..door_{D-1}``
(1 = opened). Predicates (paper, "Abstract States and Actions"):
``near_key_i``, ``near_unlocked_door_j``, ``near_locked_door_j_with_key``.
"Near" is precomputed once per (room, sector) so predicates are functions of
the abstract state alone: a key is near when it lies in the agent's sector
(its room without sectors); a door when its cell is in, or 4-adjacent to, a
cell of the agent's sector (its room without sectors).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from torchrl.data import Binary, Unbounded

from daqn.abstraction.projection import Projection
from daqn.abstraction.spec import AbstractionSpec, Attribute

__all__ = ["GridWorldProjection"]


def _cells(raw) -> set:
    """Normalise ``sector_cells`` output (pairs ``(x, y)`` or a bool mask ``[H, W]``) to a set."""
    if isinstance(raw, (set, frozenset, list, tuple)):
        return {(int(x), int(y)) for x, y in raw}
    arr = np.asarray(raw)
    if arr.dtype == np.bool_ and arr.ndim == 2:
        ys, xs = np.nonzero(arr)
        return {(int(x), int(y)) for x, y in zip(xs, ys)}
    if arr.size == 0:
        return set()
    arr = arr.reshape(-1, 2)
    return {(int(x), int(y)) for x, y in arr}


class GridWorldProjection(Projection):
    """Rooms/sectors + keys + doors abstraction of a ``GridWorldEnv``.

    Args:
        env_unwrapped_or_metadata: the grid env (wrapped or not; ``.unwrapped`` is used)
            or any object with ``num_rooms``, ``keys``, ``doors`` (lists of
            ``(room_index, x, y)``), ``num_sectors_per_room``, ``max_sectors`` and
            ``sector_cells(room, label)`` (and ``sector_file``, ``None`` when no sector file
            is loaded). Only read here; no reference is kept, so the
            projection pickles cheaply into ParallelEnv workers.
        use_sectors: ``None`` uses sectors when a sector file is loaded; ``True`` requires
            one (``ValueError`` otherwise); ``False`` ignores it (room-level abstraction).

    Example:
        >>> import gymnasium as gym, daqn.envs.gridworld  # registers daqn/ToyMR-v0
        >>> proj = GridWorldProjection(gym.make("daqn/ToyMR-v0"))
        >>> env = gym.make("daqn/ToyMR-v0"); _, info = env.reset(seed=0)
        >>> abstract, predicates = proj(info)
        >>> proj.spec.describe(abstract)  # doctest: +SKIP
        'room=0 sector=0 keys_held=0 key_0=0 ... door_0=0 ...'
    """

    def __init__(self, env_unwrapped_or_metadata, use_sectors: bool | None = None):
        meta = getattr(env_unwrapped_or_metadata, "unwrapped", env_unwrapped_or_metadata)
        for attr in ("num_rooms", "keys", "doors"):
            if not hasattr(meta, attr):
                raise TypeError(f"GridWorldProjection: {type(meta).__name__} has no attribute {attr!r}")
        num_rooms = int(meta.num_rooms)
        keys = [tuple(int(v) for v in k) for k in meta.keys]
        doors = [tuple(int(v) for v in d) for d in meta.doors]
        max_sectors = int(getattr(meta, "max_sectors", 0) or 0)
        per_room = list(getattr(meta, "num_sectors_per_room", None) or [0] * num_rooms)
        # GridWorldEnv reports 1 sector per room without a sector file: trust ``sector_file``
        has_sectors = max_sectors > 0 and getattr(meta, "sector_file", True) is not None
        if use_sectors is None:
            use_sectors = has_sectors
        elif use_sectors and not has_sectors:
            raise ValueError("GridWorldProjection(use_sectors=True): the env has no sector file loaded")
        self.use_sectors = bool(use_sectors)
        self.num_keys, self.num_doors, self.num_rooms = len(keys), len(doors), num_rooms

        attrs = [Attribute("room", num_rooms)]
        if self.use_sectors:
            attrs.append(Attribute("sector", max_sectors))
        attrs.append(Attribute("keys_held", len(keys) + 1, counter=True))
        attrs += [Attribute(f"key_{i}", 2) for i in range(len(keys))]
        attrs += [Attribute(f"door_{j}", 2) for j in range(len(doors))]
        preds = [f"near_key_{i}" for i in range(len(keys))]
        preds += [f"near_unlocked_door_{j}" for j in range(len(doors))]
        preds += [f"near_locked_door_{j}_with_key" for j in range(len(doors))]
        self.spec = AbstractionSpec(attrs, preds)
        self._sizes = np.asarray(self.spec.sizes, dtype=np.int64)
        self._kh = self.spec.index("keys_held")
        self._key_slice = slice(self._kh + 1, self._kh + 1 + len(keys))
        self._door_slice = slice(self._key_slice.stop, self._key_slice.stop + len(doors))

        # near tables, indexed [room, sector label (0 without sectors)]
        n_labels = max_sectors if self.use_sectors else 1
        self.key_near = np.zeros((num_rooms, n_labels, len(keys)), dtype=bool)
        self.door_near = np.zeros((num_rooms, n_labels, len(doors)), dtype=bool)
        for r in range(num_rooms):
            if not self.use_sectors:
                self.key_near[r, 0] = [k[0] == r for k in keys]
                self.door_near[r, 0] = [d[0] == r for d in doors]
                continue
            for label in range(int(per_room[r]) if r < len(per_room) else 0):
                cells = _cells(meta.sector_cells(r, label))
                ring = cells | {(x + dx, y + dy) for x, y in cells
                                for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))}
                self.key_near[r, label] = [k[0] == r and (k[1], k[2]) in cells for k in keys]
                self.door_near[r, label] = [d[0] == r and (d[1], d[2]) in ring for d in doors]

        self.info_keys = {
            "room": Unbounded((), dtype=torch.int64),
            "keys_held": Unbounded((), dtype=torch.int64),
            "keys_collected": Binary(n=len(keys), shape=(len(keys),), dtype=torch.bool),
            "doors_opened": Binary(n=len(doors), shape=(len(doors),), dtype=torch.bool),
        }
        if self.use_sectors:
            self.info_keys["sector"] = Unbounded((), dtype=torch.int64)

    def abstract_of(self, info: Mapping) -> np.ndarray:
        """The attribute vector of one true state (validated; raises ``ValueError``)."""
        vals = [int(np.asarray(info["room"]))]
        if self.use_sectors:
            vals.append(int(np.asarray(info["sector"])))
        vals.append(int(np.asarray(info["keys_held"])))
        kc = np.asarray(info["keys_collected"], dtype=np.int64).reshape(-1)
        do = np.asarray(info["doors_opened"], dtype=np.int64).reshape(-1)
        if kc.size != self.num_keys or do.size != self.num_doors:
            raise ValueError(
                f"GridWorldProjection: info has {kc.size} keys / {do.size} doors, "
                f"the map has {self.num_keys} / {self.num_doors}"
            )
        abstract = np.concatenate([np.asarray(vals, dtype=np.int64), kc, do])
        if not ((abstract >= 0).all() and (abstract < self._sizes).all()):  # cheap check first
            self.spec.validate(abstract, where="GridWorldProjection")
        return abstract

    def inventory(self, abstract) -> tuple[int, int, int]:
        """``(keys_held, collected, opened)`` of an abstract state, the bitmasks as in ``GridState``
        (the inverse of :meth:`abstract_of` for everything but the agent's cell)."""
        a = np.asarray(abstract, dtype=np.int64).reshape(-1)
        collected = sum(int(v) << i for i, v in enumerate(a[self._key_slice]))
        opened = sum(int(v) << j for j, v in enumerate(a[self._door_slice]))
        return int(a[self._kh]), collected, opened

    def predicates(self, abstract) -> np.ndarray:
        """Predicates of an abstract state (uses only the abstract vector)."""
        a = np.asarray(abstract, dtype=np.int64).reshape(-1)
        label = int(a[1]) if self.use_sectors else 0
        collected = a[self._key_slice].astype(bool)
        opened = a[self._door_slice].astype(bool)
        key_near = self.key_near[int(a[0]), label]
        door_near = self.door_near[int(a[0]), label]
        has_key = a[self._kh] > 0
        return np.concatenate([key_near & ~collected, door_near & opened, door_near & ~opened & has_key])

    def project(self, info: Mapping) -> tuple:
        abstract = self.abstract_of(info)
        return abstract, self.predicates(abstract)
