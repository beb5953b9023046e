"""Frames of the grid world: grid planes, 84x84 gray pixels, colour frames, and map pictures.

Every frame depends only on (room, agent cell, which of the room's keys/doors remain, keys held,
lives), so :class:`FrameRenderer` renders each such combination once and returns the cached,
read-only array afterwards: a step costs a dictionary look-up, never a resize.

Screen layout (as in the original): the current room at 10 px a cell below a 10 px status strip
that shows one yellow square per held key from the left and one green square per life from the
right. Pixel observations are that screen in gray, area-resized to 84x84.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from daqn.envs.gridworld.maps import DOOR, KEY, TRAP, UNREACHABLE, WALL, GridMap, parse_map, parse_sectors

__all__ = ["FrameRenderer", "draw_map", "CELL_PX", "SCREEN_SIZE", "NUM_PLANES"]

CELL_PX = 10
SCREEN_SIZE = 84
NUM_PLANES = 6  # wall, key, door, trap, agent, status

COLOURS = {
    "floor": (0, 0, 0),
    "wall": (160, 160, 160),
    "unreachable": (160, 160, 160),
    "key": (255, 220, 0),
    "door": (0, 0, 255),
    "trap": (255, 0, 0),
    "agent": (255, 255, 255),
    "goal": (0, 128, 128),
    "life": (0, 200, 0),
}
_CODE_COLOUR = {WALL: "wall", UNREACHABLE: "unreachable", KEY: "key", DOOR: "door", TRAP: "trap"}


def _area_matrix(n_out: int, n_in: int) -> np.ndarray:
    """Row-stochastic matrix that averages input pixels over each output pixel's footprint."""
    m = np.zeros((n_out, n_in), np.float64)
    scale = n_in / n_out
    for i in range(n_out):
        lo, hi = i * scale, (i + 1) * scale
        for j in range(int(np.floor(lo)), min(n_in, int(np.ceil(hi)))):
            m[i, j] = min(hi, j + 1) - max(lo, j)
    return m / m.sum(axis=1, keepdims=True)


class FrameRenderer:
    """Caches the frames of one map.

    Args:
        grid_map: the parsed map.

    Each method takes ``(room, x, y, keys_left, doors_left, keys_held, lives)`` where
    ``keys_left``/``doors_left`` are bitmasks over the room's own keys/doors (bit i = the room's
    i-th object, in (y, x) order, is still there).
    """

    CACHE_SIZE = 30_000  # frames per kind; the cache is emptied when full (bounds memory)

    def __init__(self, grid_map: GridMap):
        self.grid_map = grid_map
        self.max_h = max(r.height for r in grid_map.rooms)
        self.max_w = max(r.width for r in grid_map.rooms)
        self.room_keys = [[(x, y) for (r, x, y) in grid_map.keys if r == i] for i in range(len(grid_map.rooms))]
        self.room_doors = [[(x, y) for (r, x, y) in grid_map.doors if r == i] for i in range(len(grid_map.rooms))]
        self._grid: dict = {}
        self._pixels: dict = {}
        self._rgb: dict = {}
        self._resize: dict = {}

    # ----- colour screen ---------------------------------------------------------------
    def rgb(self, room, x, y, keys_left, doors_left, keys_held, lives) -> np.ndarray:
        """Colour screen uint8 [10 + 10 H, 10 W, 3] (status strip on top)."""
        key = (room, x, y, keys_left, doors_left, keys_held, lives)
        frame = self._rgb.get(key)
        if frame is None:
            frame = self._draw_rgb(*key)
            frame.flags.writeable = False
            if len(self._rgb) >= self.CACHE_SIZE:
                self._rgb.clear()
            self._rgb[key] = frame
        return frame

    def _draw_rgb(self, room, x, y, keys_left, doors_left, keys_held, lives) -> np.ndarray:
        info = self.grid_map.rooms[room]
        p = CELL_PX
        frame = np.zeros((p + info.height * p, info.width * p, 3), np.uint8)
        body = frame[p:]
        if info.is_goal:
            body[:] = COLOURS["goal"]
        else:
            for cy in range(info.height):
                for cx in range(info.width):
                    name = _CODE_COLOUR.get(int(info.cells[cy, cx]))
                    if name in ("key", "door"):
                        objs = self.room_keys[room] if name == "key" else self.room_doors[room]
                        mask = keys_left if name == "key" else doors_left
                        if not (mask >> objs.index((cx, cy))) & 1:
                            name = None
                    if name is not None:
                        body[cy * p:(cy + 1) * p, cx * p:(cx + 1) * p] = COLOURS[name]
        body[y * p:(y + 1) * p, x * p:(x + 1) * p] = COLOURS["agent"]
        width = frame.shape[1]
        for i in range(min(keys_held, width // p)):
            frame[1:p - 1, i * p + 1:(i + 1) * p - 1] = COLOURS["key"]
        for i in range(min(lives, width // p)):
            frame[1:p - 1, width - (i + 1) * p + 1:width - i * p - 1] = COLOURS["life"]
        return frame

    # ----- gray 84x84 ------------------------------------------------------------------
    def pixels(self, room, x, y, keys_left, doors_left, keys_held, lives) -> np.ndarray:
        """Gray observation uint8 [84, 84]: the colour screen in luminance, area-resized."""
        key = (room, x, y, keys_left, doors_left, keys_held, lives)
        frame = self._pixels.get(key)
        if frame is None:
            rgb = self._draw_rgb(*key).astype(np.float64)
            gray = rgb @ np.array([0.299, 0.587, 0.114])
            shape = gray.shape
            if shape not in self._resize:
                self._resize[shape] = (_area_matrix(SCREEN_SIZE, shape[0]), _area_matrix(SCREEN_SIZE, shape[1]))
            ry, rx = self._resize[shape]
            frame = np.clip(np.rint(ry @ gray @ rx.T), 0, 255).astype(np.uint8)
            frame.flags.writeable = False
            if len(self._pixels) >= self.CACHE_SIZE:
                self._pixels.clear()
            self._pixels[key] = frame
        return frame

    # ----- grid planes -----------------------------------------------------------------
    def grid(self, room, x, y, keys_left, doors_left, keys_held, lives) -> np.ndarray:
        """0/1 planes uint8 [6, H_max, W_max]: wall, key, door, trap, agent, status.

        The padding beyond a smaller room counts as wall. Status: row 0 has one cell per held
        key from the left, the last row one cell per remaining life from the left.
        """
        key = (room, x, y, keys_left, doors_left, keys_held, lives)
        planes = self._grid.get(key)
        if planes is None:
            info = self.grid_map.rooms[room]
            planes = np.zeros((NUM_PLANES, self.max_h, self.max_w), np.uint8)
            planes[0] = 1
            planes[0, :info.height, :info.width] = 0
            if not info.is_goal:
                cells = info.cells
                planes[0, :info.height, :info.width] = (cells == WALL) | (cells == UNREACHABLE)
                planes[3, :info.height, :info.width] = cells == TRAP
                for i, (cx, cy) in enumerate(self.room_keys[room]):
                    planes[1, cy, cx] = (keys_left >> i) & 1
                for i, (cx, cy) in enumerate(self.room_doors[room]):
                    planes[2, cy, cx] = (doors_left >> i) & 1
            planes[4, y, x] = 1
            planes[5, 0, :min(keys_held, self.max_w)] = 1
            planes[5, -1, :min(lives, self.max_w)] = 1
            planes.flags.writeable = False
            if len(self._grid) >= self.CACHE_SIZE:
                self._grid.clear()
            self._grid[key] = planes
        return planes


def draw_map(path_png, map_file, sector_file=None, cell_px: int = 12) -> Path:
    """Draws all rooms of a map at their grid positions into a PNG (matplotlib).

    With ``sector_file`` the floor cells are tinted by sector (neighbouring sectors get distinct
    hues) and labelled with their local sector index.

    Example:
        >>> draw_map("docs/img/toy_mr.png", "daqn/envs/maps/toy_mr.txt",
        ...          "daqn/envs/maps/toy_mr_abs.txt")  # doctest: +SKIP
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid_map = parse_map(map_file)
    sectors = parse_sectors(sector_file, grid_map) if sector_file else None
    xs = [r.xy[0] for r in grid_map.rooms]
    ys = [r.xy[1] for r in grid_map.rooms]
    rw = max(r.width for r in grid_map.rooms)
    rh = max(r.height for r in grid_map.rooms)
    gap = 1
    nx, ny = max(xs) - min(xs) + 1, max(ys) - min(ys) + 1
    canvas = np.ones((ny * (rh + gap) + gap, nx * (rw + gap) + gap, 3))
    palette = plt.get_cmap("tab20")
    texts = []
    for r, room in enumerate(grid_map.rooms):
        ox = gap + (room.xy[0] - min(xs)) * (rw + gap)
        oy = gap + (room.xy[1] - min(ys)) * (rh + gap)
        block = canvas[oy:oy + room.height, ox:ox + room.width]
        if room.is_goal:
            block[:] = np.array(COLOURS["goal"]) / 255
            texts.append((ox + room.width / 2 - 0.5, oy + room.height / 2 - 0.5, "G", 20, "black"))
            continue
        for cy in range(room.height):
            for cx in range(room.width):
                code = int(room.cells[cy, cx])
                name = _CODE_COLOUR.get(code)
                if name is not None and name != "unreachable":
                    block[cy, cx] = np.array(COLOURS[name]) / 255
                elif name == "unreachable":
                    block[cy, cx] = (0.85, 0.85, 0.85)
                elif sectors is not None and sectors.labels[r][cy, cx] >= 0:
                    label = int(sectors.labels[r][cy, cx])
                    block[cy, cx] = 0.55 + 0.45 * np.array(palette((2 * label + r) % 20)[:3])
                else:
                    block[cy, cx] = (0.1, 0.1, 0.1) if sectors is None else (0.3, 0.3, 0.3)
                if sectors is not None and sectors.labels[r][cy, cx] >= 0 and code in (0,):
                    texts.append((ox + cx, oy + cy, str(int(sectors.labels[r][cy, cx])), 5, "black"))
        if r == grid_map.start_room:
            sx, sy = grid_map.start_cell
            texts.append((ox + sx, oy + sy, "S", 9, "white" if sectors is None else "black"))
    dpi = 100
    fig = plt.figure(figsize=(canvas.shape[1] * cell_px / dpi, canvas.shape[0] * cell_px / dpi), dpi=dpi)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(canvas, interpolation="nearest")
    for tx, ty, label, size, colour in texts:
        ax.text(tx, ty, label, ha="center", va="center", fontsize=size * cell_px / 12, color=colour)
    ax.set_axis_off()
    path_png = Path(path_png)
    path_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path_png, dpi=dpi)
    plt.close(fig)
    return path_png
