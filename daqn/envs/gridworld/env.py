"""GridWorldEnv: one gymnasium engine for Four Rooms and Toy Montezuma's Revenge.

Rules (the original DAQN dynamics, edge cases decided here):

* Actions 0 up, 1 right, 2 down, 3 left; anything else raises ``ValueError``.
* Moving into a wall (or a missing, unreachable row) is no move. Moving off a room edge enters
  the neighbouring room on the opposite edge; with no neighbour there, or when that entry cell is
  blocked, it is no move.
* Stepping on a key picks it up (``keys_held`` + 1, the key vanishes).
* A locked door without a key blocks; with a key the agent moves onto it, the key is used up and
  the door vanishes for the rest of the episode.
* A trap: the agent does not move and loses a life; with lives left it is put back on the cell
  where it entered the current room; at 0 lives the episode terminates.
* Entering the goal room gives reward 1 and terminates. There is no other reward.
* ``max_steps`` steps without termination -> ``truncated=True`` (``None``: no limit, the paper's Toy MR).
* Sticky actions: with ``repeat_action_probability`` p the previous action is repeated (RNG
  seeded by ``reset(seed=...)``).

The true state is in ``info`` at reset and every step (see docs/architecture.md). For search,
``get_state``/``set_state`` and the render-free ``transition(state, action)`` are provided.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from daqn.envs.gridworld.maps import DOOR, KEY, TRAP, parse_map, parse_sectors
from daqn.envs.gridworld.render import NUM_PLANES, SCREEN_SIZE, FrameRenderer
from daqn.errors import ConfigError

__all__ = ["GridWorldEnv", "GridState", "MAPS_DIR", "default_map"]

MAPS_DIR = Path(__file__).resolve().parents[1] / "maps"
_MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))  # up, right, down, left
_BLOCKED, _OPEN, _KEY, _DOOR, _TRAP = 0, 1, 2, 3, 4


def default_map(name: str) -> str:
    """Path of one of the project's own maps, e.g. ``default_map("toy_mr.txt")``."""
    return str(MAPS_DIR / name)


def sector_file_beside(map_file) -> str | None:
    """``<stem>_abs.txt`` beside ``map_file`` (the original code's naming: ``full_mr_map.txt`` and
    ``full_mr_map_abs.txt``) when it exists, else None (the map runs without sectors)."""
    candidate = Path(map_file).with_name(f"{Path(map_file).stem}_abs.txt")
    return str(candidate) if candidate.is_file() else None


def make_toy_mr(map_file=None, sector_file=None, **kwargs) -> "GridWorldEnv":
    """``gym.make("daqn/ToyMR-v0")``: the project's map and sectors; a map of your own takes the
    sector file beside it (:func:`sector_file_beside`) unless ``sector_file`` names one, never the
    project's (whose rooms would not match)."""
    if map_file is None:
        map_file = default_map("toy_mr.txt")
    if sector_file is None:
        sector_file = sector_file_beside(map_file)
    return GridWorldEnv(map_file, sector_file, **kwargs)


class GridState(NamedTuple):
    """Full, picklable, hashable state. ``collected``/``opened`` are bitmasks over keys/doors.

    ``entry_x, entry_y``: the cell where the agent entered the current room (trap respawn).
    ``last_action``: the previously executed action (-1 before the first step).
    """

    room: int
    x: int
    y: int
    keys_held: int
    collected: int
    opened: int
    lives: int
    entry_x: int
    entry_y: int
    steps: int
    last_action: int


class GridWorldEnv(gym.Env):
    """Grid world of rooms with keys, locked doors, traps and a goal room.

    Args:
        map_file: map text file (default: the project's Four Rooms).
        sector_file: optional sector file; gives ``info["sector"]`` (else -1).
        obs_mode: ``"grid"`` (uint8 [6, H, W] 0/1 planes) or ``"pixels"`` (uint8 [84, 84]).
        lives: lives at reset (>= 1).
        max_steps: step cap of an episode (truncation); ``None`` for none.
        repeat_action_probability: sticky-action probability in [0, 1).
        render_mode: None or ``"rgb_array"``.

    Example:
        >>> env = GridWorldEnv(default_map("toy_mr.txt"), default_map("toy_mr_abs.txt"))
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(1)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}
    VIEW_CACHE_SIZE = 100_000

    def __init__(self, map_file=None, sector_file=None, obs_mode: str = "grid", lives: int = 1,
                 max_steps: int | None = 10_000, repeat_action_probability: float = 0.0, render_mode=None):
        if obs_mode not in ("grid", "pixels"):
            raise ConfigError(f"GridWorldEnv: obs_mode must be 'grid' or 'pixels', got {obs_mode!r}")
        if int(lives) < 1:
            raise ValueError(f"GridWorldEnv: lives must be >= 1, got {lives}")
        if max_steps is not None and int(max_steps) < 1:
            raise ValueError(f"GridWorldEnv: max_steps must be >= 1 or None (no limit), got {max_steps}")
        if not 0.0 <= float(repeat_action_probability) < 1.0:
            raise ValueError(f"GridWorldEnv: repeat_action_probability must be in [0, 1), got {repeat_action_probability}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"GridWorldEnv: render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.map_file = str(map_file) if map_file is not None else default_map("four_rooms.txt")
        self.sector_file = str(sector_file) if sector_file is not None else None
        self.obs_mode = obs_mode
        self.start_lives = int(lives)
        self.max_steps = math.inf if max_steps is None else int(max_steps)
        self.repeat_action_probability = float(repeat_action_probability)
        self.render_mode = render_mode

        self.grid_map = parse_map(self.map_file)
        self.sector_map = parse_sectors(self.sector_file, self.grid_map) if self.sector_file else None
        gm = self.grid_map
        self.rooms: list[tuple[int, int]] = [r.xy for r in gm.rooms]
        self.num_rooms = len(self.rooms)
        self.goal_room = gm.goal_room
        self.keys: list[tuple[int, int, int]] = list(gm.keys)
        self.doors: list[tuple[int, int, int]] = list(gm.doors)
        if self.sector_map is not None:
            self.num_sectors_per_room = self.sector_map.num_sectors_per_room
        else:
            self.num_sectors_per_room = [1] * self.num_rooms
        self.max_sectors = max(self.num_sectors_per_room)
        self._build_tables()

        self.renderer = FrameRenderer(gm)
        if obs_mode == "grid":
            shape = (NUM_PLANES, self.renderer.max_h, self.renderer.max_w)
            self.observation_space = spaces.Box(0, 1, shape, np.uint8)
            self._frame = self.renderer.grid
        else:
            self.observation_space = spaces.Box(0, 255, (SCREEN_SIZE, SCREEN_SIZE), np.uint8)
            self._frame = self.renderer.pixels
        self.action_space = spaces.Discrete(4)
        self._rng = np.random.default_rng()
        self._set_fields(self.start_state())

    # ----- tables ----------------------------------------------------------------------
    def _build_tables(self) -> None:
        """Python lists for the hot path: cell kinds, neighbours, object bits, info arrays."""
        gm = self.grid_map
        index = gm.room_index
        key_bit = {(r, x, y): 1 << i for i, (r, x, y) in enumerate(self.keys)}
        door_bit = {(r, x, y): 1 << i for i, (r, x, y) in enumerate(self.doors)}
        kinds = {0: _OPEN, 1: _BLOCKED, KEY: _KEY, DOOR: _DOOR, TRAP: _TRAP, 5: _BLOCKED}
        self._kind, self._bit, self._size, self._neigh = [], [], [], []
        self._local_keys, self._local_doors = [], []
        for r, room in enumerate(gm.rooms):
            w, h = room.width, room.height
            self._size.append((w, h))
            if room.is_goal:
                self._kind.append([[_OPEN] * w for _ in range(h)])
            else:
                self._kind.append([[kinds[int(c)] for c in row] for row in room.cells])
            self._bit.append([[key_bit.get((r, x, y), door_bit.get((r, x, y), 0)) for x in range(w)] for y in range(h)])
            self._local_keys.append([key_bit[k] for k in self.keys if k[0] == r])
            self._local_doors.append([door_bit[d] for d in self.doors if d[0] == r])
            rx, ry = room.xy
            self._neigh.append([index.get((rx + dx, ry + dy), -1) for dx, dy in _MOVES])
        if self.sector_map is not None:
            self._sector = [lab.tolist() for lab in self.sector_map.labels]
        else:
            self._sector = [[[-1] * w for _ in range(h)] for (w, h) in self._size]
        self._scalar = [np.int64(v) for v in range(-1, max(256, self.start_lives + 2, len(self.keys) + 2))]
        self._room_xy = [self._readonly(np.array(xy, np.int64)) for xy in self.rooms]
        self._cell = [[[self._readonly(np.array((x, y), np.int64)) for x in range(w)] for y in range(h)] for (w, h) in self._size]
        self._masks: dict = {}
        self._views: dict = {}
        self._num_keys = len(self.keys)

    @staticmethod
    def _readonly(a: np.ndarray) -> np.ndarray:
        a.flags.writeable = False
        return a

    def _bool_array(self, mask: int, n: int) -> np.ndarray:
        key = (mask, n)
        arr = self._masks.get(key)
        if arr is None:
            arr = self._readonly(np.array([(mask >> i) & 1 for i in range(n)], np.bool_))
            self._masks[key] = arr
        return arr

    # ----- state -----------------------------------------------------------------------
    def start_state(self) -> GridState:
        """The state after reset (no RNG involved)."""
        sx, sy = self.grid_map.start_cell
        return GridState(self.grid_map.start_room, sx, sy, 0, 0, 0, self.start_lives, sx, sy, 0, -1)

    def get_state(self) -> GridState:
        """Snapshot of the full state (cheap; a NamedTuple of ints)."""
        return GridState(self._room, self._x, self._y, self._held, self._coll, self._open,
                         self._lives, self._ex, self._ey, self._steps, self._last)

    def set_state(self, state) -> None:
        """Restores a snapshot from :meth:`get_state` or :meth:`transition`."""
        try:
            state = GridState(*state)
        except TypeError as err:
            raise ValueError(f"GridWorldEnv.set_state: expected a GridState of 11 ints, got {state!r}") from err
        if not 0 <= state.room < self.num_rooms:
            raise ValueError(f"GridWorldEnv.set_state: room {state.room} out of range 0..{self.num_rooms - 1}")
        w, h = self._size[state.room]
        if not (0 <= state.x < w and 0 <= state.y < h):
            raise ValueError(f"GridWorldEnv.set_state: cell ({state.x},{state.y}) outside room {state.room} ({w}x{h})")
        self._set_fields(state)

    def _set_fields(self, s: GridState) -> None:
        (self._room, self._x, self._y, self._held, self._coll, self._open, self._lives,
         self._ex, self._ey, self._steps, self._last) = s
        self._done = s.room == self.goal_room or s.lives <= 0

    def is_terminal(self, state) -> bool:
        """True when ``state`` is in the goal room or has no lives left."""
        return state[0] == self.goal_room or state[6] <= 0

    # ----- dynamics --------------------------------------------------------------------
    def _advance(self, room, x, y, held, coll, opened, lives, ex, ey, action):
        """One move by the rules; returns the new fields, the reward and terminated."""
        dx, dy = _MOVES[action]
        nx, ny, nroom = x + dx, y + dy, room
        w, h = self._size[room]
        if not (0 <= nx < w and 0 <= ny < h):
            nroom = self._neigh[room][action]
            if nroom < 0:
                return room, x, y, held, coll, opened, lives, ex, ey, 0.0, False
            nw, nh = self._size[nroom]
            if action == 0:
                ny = nh - 1
            elif action == 1:
                nx = 0
            elif action == 2:
                ny = 0
            else:
                nx = nw - 1
            if not (0 <= nx < nw and 0 <= ny < nh):
                return room, x, y, held, coll, opened, lives, ex, ey, 0.0, False
            if nroom == self.goal_room:
                return nroom, nx, ny, held, coll, opened, lives, nx, ny, 1.0, True
        kind = self._kind[nroom][ny][nx]
        if kind == _BLOCKED:
            return room, x, y, held, coll, opened, lives, ex, ey, 0.0, False
        if kind == _KEY:
            bit = self._bit[nroom][ny][nx]
            if not coll & bit:
                coll |= bit
                held += 1
        elif kind == _DOOR:
            bit = self._bit[nroom][ny][nx]
            if not opened & bit:
                if held == 0:
                    return room, x, y, held, coll, opened, lives, ex, ey, 0.0, False
                opened |= bit
                held -= 1
        elif kind == _TRAP:
            lives -= 1
            if lives <= 0:
                return room, x, y, held, coll, opened, 0, ex, ey, 0.0, True
            return room, ex, ey, held, coll, opened, lives, ex, ey, 0.0, False
        if nroom != room:
            ex, ey = nx, ny
        return nroom, nx, ny, held, coll, opened, lives, ex, ey, 0.0, False

    def transition(self, state, action: int):
        """Render-free, side-effect-free step for search: ``(state', reward, terminated)``.

        Deterministic (sticky actions are not applied). A terminal state maps to itself.
        """
        action = self._check_action(action)
        s = GridState(*state)
        if self.is_terminal(s):
            return s, 0.0, True
        *fields, reward, terminated = self._advance(*s[:9], action)
        return GridState(*fields, s.steps + 1, action), reward, terminated

    def successor(self, core: tuple, action: int):
        """Fastest search step on ``core = state[:9]`` (no step count, no checks).

        Returns ``(core', reward, terminated)``; for breadth-first search over the true state.
        With one life the entry cell (core[7:9]) never matters, so ``core[:6]`` identifies a state.
        """
        out = self._advance(*core, action)
        return out[:9], out[9], out[10]

    @staticmethod
    def _check_action(action) -> int:
        if type(action) is int and 0 <= action < 4:
            return action
        try:
            value = int(action)
        except (TypeError, ValueError):
            raise ValueError(f"GridWorldEnv: action must be an int in 0..3, got {action!r}") from None
        if value != action or not 0 <= value < 4:
            raise ValueError(f"GridWorldEnv: action must be an int in 0..3, got {action!r}")
        return value

    # ----- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._set_fields(self.start_state())
        return self._view()

    def step(self, action):
        if not (type(action) is int and 0 <= action < 4):
            action = self._check_action(action)
        if self._done:
            obs, info = self._view()
            return obs, 0.0, True, False, info
        if self.repeat_action_probability > 0.0 and self._last >= 0:
            if self._rng.random() < self.repeat_action_probability:
                action = self._last
        (self._room, self._x, self._y, self._held, self._coll, self._open, self._lives,
         self._ex, self._ey, reward, terminated) = self._advance(
            self._room, self._x, self._y, self._held, self._coll, self._open, self._lives,
            self._ex, self._ey, action)
        self._steps += 1
        self._last = action
        self._done = terminated
        truncated = not terminated and self._steps >= self.max_steps
        view = self._views.get((self._room, self._x, self._y, self._held, self._coll, self._open, self._lives))
        if view is None:
            obs, info = self._view()
            return obs, reward, terminated, truncated, info
        ints, bools = view[2].copy(), view[3].copy()
        nk = self._num_keys
        return view[0].copy(), reward, terminated, truncated, {
            "room": view[4], "room_xy": ints[:2], "cell": ints[2:], "sector": view[5],
            "keys_held": view[6], "keys_collected": bools[:nk], "doors_opened": bools[nk:], "lives": view[7]}

    def _view(self):
        """(observation, fresh info dict) of the current state, cached by the true state.

        The cache holds read-only arrays; callers get fresh writable copies (TorchRL's
        ``torch.as_tensor`` shares memory, so handing out the cached arrays could corrupt them).
        The cache is emptied when it exceeds ``VIEW_CACHE_SIZE``.
        """
        key = (self._room, self._x, self._y, self._held, self._coll, self._open, self._lives)
        view = self._views.get(key)
        if view is None:
            if len(self._views) >= self.VIEW_CACHE_SIZE:
                self._views.clear()
            info = self._make_info()
            ints = self._readonly(np.concatenate([info["room_xy"], info["cell"]]))
            bools = self._readonly(np.concatenate([info["keys_collected"], info["doors_opened"]]))
            view = (self._observation(), info, ints, bools, info["room"], info["sector"], info["keys_held"], info["lives"])
            self._views[key] = view
        return view[0].copy(), {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in view[1].items()}

    def _object_bits(self):
        """Bitmasks of the current room's keys and doors still present (local indices)."""
        keys_left = 0
        for i, bit in enumerate(self._local_keys[self._room]):
            if not self._coll & bit:
                keys_left |= 1 << i
        doors_left = 0
        for i, bit in enumerate(self._local_doors[self._room]):
            if not self._open & bit:
                doors_left |= 1 << i
        return keys_left, doors_left

    def _observation(self) -> np.ndarray:
        keys_left, doors_left = self._object_bits()
        return self._frame(self._room, self._x, self._y, keys_left, doors_left, self._held, self._lives)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        keys_left, doors_left = self._object_bits()
        return self.renderer.rgb(self._room, self._x, self._y, keys_left, doors_left, self._held, self._lives)

    def current_observation(self) -> np.ndarray:
        """The observation of the current state (a fresh array), e.g. after :meth:`set_state`."""
        return self._view()[0]

    def current_info(self) -> dict:
        """The true state as ``info`` (fresh numpy values); changes no state (may fill the cache)."""
        return self._view()[1]

    def _make_info(self) -> dict:
        scalar = self._scalar
        room, x, y = self._room, self._x, self._y
        return {
            "room": scalar[room + 1],
            "room_xy": self._room_xy[room],
            "cell": self._cell[room][y][x],
            "sector": scalar[self._sector[room][y][x] + 1],
            "keys_held": scalar[self._held + 1],
            "keys_collected": self._bool_array(self._coll, len(self.keys)),
            "doors_opened": self._bool_array(self._open, len(self.doors)),
            "lives": scalar[self._lives + 1],
        }

    # ----- metadata helpers ------------------------------------------------------------
    def sector_cells(self, room: int, label_index: int) -> set[tuple[int, int]]:
        """Cells (x, y) of sector ``label_index`` of ``room`` (all non-wall cells without sectors)."""
        if not 0 <= room < self.num_rooms:
            raise ValueError(f"sector_cells: room {room} out of range 0..{self.num_rooms - 1}")
        if not 0 <= label_index < self.num_sectors_per_room[room]:
            raise ValueError(f"sector_cells: room {room} has {self.num_sectors_per_room[room]} sectors, got {label_index}")
        if self.sector_map is None:
            kinds = self._kind[room]
            return {(x, y) for y, row in enumerate(kinds) for x, k in enumerate(row) if k != _BLOCKED}
        ys, xs = np.nonzero(self.sector_map.labels[room] == label_index)
        return {(int(x), int(y)) for x, y in zip(xs, ys)}

    def room_index(self, xy) -> int:
        """Index of the room at room-grid coordinate ``xy``."""
        try:
            return self.rooms.index(tuple(int(v) for v in xy))
        except ValueError:
            raise ValueError(f"room_index: no room at {tuple(xy)} in {self.map_file}") from None
