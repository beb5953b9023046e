"""Parser for the DAQN text map format and its sector ("abstraction") files.

The format is the one of the original DAQN experiments, so the original files load unchanged:
blocks separated by empty lines, each with a header ``X Y W H`` (room coordinate on the room grid,
room size in cells) and up to H rows of cells (row = y, column = x):

``1`` wall, ``0`` floor, ``K`` key, ``D`` locked door, ``T`` trap, ``S`` start cell.
A body that is the single line ``G`` marks the goal room. Rows missing at the bottom of a block
are floor that cannot be reached (the engine treats them as blocked).

A sector file has the same headers; ``|`` marks a wall cell, any other character labels the
sector of the cell. Each label must be one 4-connected region of its room, and every cell the
agent can stand on (floor, start, key, door; not traps, which send it back) of a non-goal room
needs a label. A line ``G`` in a sector block is ignored (the original marks the goal room that way).

Every error raises :class:`MapFormatError` naming the file, the line and what is wrong; so do a
directory, an unreadable, binary or non-UTF-8 file. Only a missing file is a FileNotFoundError.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daqn.errors import UsageError

__all__ = [
    "MapFormatError",
    "Room",
    "GridMap",
    "SectorMap",
    "parse_map",
    "parse_sectors",
    "WALL",
    "FLOOR",
    "KEY",
    "DOOR",
    "TRAP",
    "UNREACHABLE",
]

# Cell codes of Room.cells.
FLOOR, WALL, KEY, DOOR, TRAP, UNREACHABLE = 0, 1, 2, 3, 4, 5
_CHAR_CODES = {"0": FLOOR, "1": WALL, "K": KEY, "D": DOOR, "T": TRAP, "S": FLOOR}


class MapFormatError(UsageError, ValueError):
    """A map or sector file is malformed; the message names file, line and the problem."""

    def __init__(self, path, line: int | None, problem: str):
        where = f"{path}" if line is None else f"{path}, line {line}"
        super().__init__(f"{where}: {problem}")
        self.path = str(path)
        self.line = line
        self.problem = problem


@dataclass
class Room:
    """One room: its coordinate on the room grid and its cells ``cells[y, x]`` (codes above)."""

    xy: tuple[int, int]
    width: int
    height: int
    cells: np.ndarray
    is_goal: bool = False
    header_line: int = 0


@dataclass
class GridMap:
    """A parsed map: rooms in file order, start, goal room and the object lists.

    ``keys`` and ``doors`` are lists of ``(room_index, x, y)`` ordered by (room index, y, x).
    """

    path: str
    rooms: list[Room]
    start_room: int
    start_cell: tuple[int, int]
    goal_room: int | None
    keys: list[tuple[int, int, int]] = field(default_factory=list)
    doors: list[tuple[int, int, int]] = field(default_factory=list)

    @property
    def room_index(self) -> dict[tuple[int, int], int]:
        return {room.xy: i for i, room in enumerate(self.rooms)}


@dataclass
class SectorMap:
    """Sectors per room: ``labels[r][y, x]`` is the local sector index (-1 = none).

    Local indices follow the order in which labels first appear scanning rows top to bottom.
    """

    path: str
    labels: list[np.ndarray]
    names: list[list[str]]

    @property
    def num_sectors_per_room(self) -> list[int]:
        return [len(n) for n in self.names]


def _split_blocks(path: Path, text: str):
    """Yields (header_line_number, header_text, [(line_number, row_text), ...])."""
    block: list[tuple[int, str]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r\n")
        if line.strip() == "":
            if block:
                yield block[0][0], block[0][1], block[1:]
                block = []
            continue
        block.append((number, line))
    if block:
        yield block[0][0], block[0][1], block[1:]


def _parse_header(path: Path, number: int, header: str) -> tuple[int, int, int, int]:
    parts = header.split()
    try:
        if len(parts) != 4:
            raise ValueError
        x, y, w, h = (int(p) for p in parts)
    except ValueError:
        raise MapFormatError(path, number, f"block header must be 'X Y W H' (four integers), got {header!r}") from None
    if w <= 0 or h <= 0:
        raise MapFormatError(path, number, f"room size W H must be positive, got {w} {h}")
    return x, y, w, h


def _read(path, kind: str = "map file") -> tuple[Path, str]:
    """The file's text; anything that is not a readable UTF-8 text file fails here, naming it.

    A missing file stays a FileNotFoundError (callers and tests rely on it); a directory, an
    unreadable, binary or non-UTF-8 file is a :class:`MapFormatError`, so that a wrong path in
    a config is reported as such and not as a bare OSError or UnicodeDecodeError.
    """
    path = Path(path)
    if path.is_dir():
        raise MapFormatError(path, None, f"is a directory, not a {kind}")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{kind} not found: {path}") from None
    except OSError as err:
        raise MapFormatError(path, None, f"cannot be read: {err.strerror or err}") from None
    if b"\0" in data:
        offset = data.index(b"\0")
        line = data.count(b"\n", 0, offset) + 1
        raise MapFormatError(path, line, f"looks binary, not a {kind} (NUL byte at offset {offset})")
    try:
        return path, data.decode("utf-8-sig")  # -sig: a BOM from a Windows editor is not a cell
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise MapFormatError(path, line, f"is not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start})") from None


def parse_map(path) -> GridMap:
    """Parses a map file into a :class:`GridMap`.

    Example:
        >>> gm = parse_map("daqn/envs/maps/four_rooms.txt")  # doctest: +SKIP
        >>> gm.rooms[gm.start_room].xy, gm.start_cell  # doctest: +SKIP
    """
    path, text = _read(path)
    rooms: list[Room] = []
    seen: dict[tuple[int, int], int] = {}
    start: tuple[int, int, int] | None = None
    goal_room: int | None = None
    for header_no, header, rows in _split_blocks(path, text):
        x, y, w, h = _parse_header(path, header_no, header)
        if (x, y) in seen:
            raise MapFormatError(path, header_no, f"room ({x},{y}) defined twice (first at line {seen[(x, y)]})")
        seen[(x, y)] = header_no
        index = len(rooms)
        if len(rows) == 1 and rows[0][1].strip() == "G":
            if goal_room is not None:
                raise MapFormatError(path, rows[0][0], "a second goal room 'G'")
            goal_room = index
            rooms.append(Room((x, y), w, h, np.zeros((h, w), np.uint8), True, header_no))
            continue
        if len(rows) > h:
            raise MapFormatError(path, rows[h][0], f"room ({x},{y}) has more than H={h} rows")
        cells = np.full((h, w), UNREACHABLE, np.uint8)
        for row_y, (number, row) in enumerate(rows):
            if len(row) != w:
                raise MapFormatError(path, number, f"room ({x},{y}) row has {len(row)} cells, header says W={w}")
            for col, char in enumerate(row):
                code = _CHAR_CODES.get(char)
                if code is None:
                    raise MapFormatError(path, number, f"unknown character {char!r} at column {col + 1}")
                if char == "S":
                    if start is not None:
                        raise MapFormatError(path, number, f"second start cell 'S' at column {col + 1}")
                    start = (index, col, row_y)
                cells[row_y, col] = code
        rooms.append(Room((x, y), w, h, cells, False, header_no))
    if not rooms:
        raise MapFormatError(path, None, "no room blocks found")
    if start is None:
        raise MapFormatError(path, None, "no start cell 'S'")
    keys, doors = [], []
    for r, room in enumerate(rooms):
        ys, xs = np.nonzero(room.cells == KEY)
        keys += [(r, int(cx), int(cy)) for cy, cx in zip(ys, xs)]
        ys, xs = np.nonzero(room.cells == DOOR)
        doors += [(r, int(cx), int(cy)) for cy, cx in zip(ys, xs)]
    return GridMap(str(path), rooms, start[0], (start[1], start[2]), goal_room, keys, doors)


def _is_connected(mask: np.ndarray) -> bool:
    ys, xs = np.nonzero(mask)
    todo = [(int(ys[0]), int(xs[0]))]
    seen = {todo[0]}
    h, w = mask.shape
    while todo:
        cy, cx = todo.pop()
        for ny, nx in ((cy - 1, cx), (cy + 1, cx), (cy, cx - 1), (cy, cx + 1)):
            if 0 <= ny < h and 0 <= nx < w and mask[ny, nx] and (ny, nx) not in seen:
                seen.add((ny, nx))
                todo.append((ny, nx))
    return len(seen) == int(mask.sum())


# Cells the agent can stand on: a trap sends it back, a wall or an unreachable cell never admits it.
_STANDABLE = {FLOOR: "floor", KEY: "a key", DOOR: "a door"}


def _check_floor_labelled(path: Path, room: Room, labels: np.ndarray, row_lines: list[int]) -> None:
    """Every cell the agent can stand on needs a sector: else the run dies on sector -1 hours later."""
    if room.is_goal:  # entering it ends the episode
        return
    ys, xs = np.nonzero(np.isin(room.cells, list(_STANDABLE)) & (labels < 0))
    if not len(ys):
        return
    cy, cx = int(ys[0]), int(xs[0])
    x, y = room.xy
    kind = _STANDABLE[int(room.cells[cy, cx])]
    more = f" (and {len(ys) - 1} more in this room)" if len(ys) > 1 else ""
    if cy < len(row_lines):
        raise MapFormatError(path, row_lines[cy], f"room ({x},{y}): no sector label at column {cx + 1} "
                             f"(cell x={cx}, y={cy}), which is {kind} in the map{more}")
    raise MapFormatError(path, row_lines[-1] if row_lines else None,
                         f"room ({x},{y}): block ends before row {cy + 1}, but cell x={cx}, y={cy} "
                         f"is {kind} in the map and needs a sector label{more}")


def parse_sectors(path, grid_map: GridMap) -> SectorMap:
    """Parses a sector file and checks it against ``grid_map`` (same rooms, labels off walls).

    Blocks may come in any order; they are matched to the map's rooms by their ``X Y``.
    """
    path, text = _read(path, "sector file")
    room_index = grid_map.room_index
    labels = [np.full((room.height, room.width), -1, np.int64) for room in grid_map.rooms]
    names: list[list[str] | None] = [None] * len(grid_map.rooms)
    first_seen_line: dict[tuple[int, str], int] = {}
    for header_no, header, rows in _split_blocks(path, text):
        x, y, w, h = _parse_header(path, header_no, header)
        if (x, y) not in room_index:
            raise MapFormatError(path, header_no, f"room ({x},{y}) is not a room of map {grid_map.path}")
        r = room_index[(x, y)]
        room = grid_map.rooms[r]
        if names[r] is not None:
            raise MapFormatError(path, header_no, f"room ({x},{y}) defined twice")
        if (w, h) != (room.width, room.height):
            raise MapFormatError(path, header_no, f"room ({x},{y}) is {w}x{h} here but {room.width}x{room.height} in the map")
        rows = [(n, row) for n, row in rows if row.strip() != "G"]
        if len(rows) > h:
            raise MapFormatError(path, rows[h][0], f"room ({x},{y}) has more than H={h} rows")
        order: list[str] = []
        for row_y, (number, row) in enumerate(rows):
            if len(row) != w:
                raise MapFormatError(path, number, f"room ({x},{y}) row has {len(row)} cells, header says W={w}")
            for col, char in enumerate(row):
                if char == "|":
                    continue
                if char.isspace():
                    raise MapFormatError(path, number, f"blank sector label at column {col + 1}")
                if not room.is_goal and room.cells[row_y, col] in (WALL, UNREACHABLE):
                    raise MapFormatError(path, number, f"sector label {char!r} at column {col + 1} lies on a wall of room ({x},{y})")
                if char not in order:
                    order.append(char)
                    first_seen_line[(r, char)] = number
                labels[r][row_y, col] = order.index(char)
        for i, char in enumerate(order):
            if not _is_connected(labels[r] == i):
                raise MapFormatError(path, first_seen_line[(r, char)], f"sector {char!r} of room ({x},{y}) is not one 4-connected region")
        names[r] = order
        _check_floor_labelled(path, room, labels[r], [n for n, _ in rows] or [header_no])
    missing = [grid_map.rooms[r].xy for r, n in enumerate(names) if n is None]
    if missing:
        raise MapFormatError(path, None, f"no sector block for map rooms {missing}")
    return SectorMap(str(path), labels, names)  # type: ignore[arg-type]
