"""PIL's bilinear resize of a stream of 8-bit frames, recomputed only where a frame changed.

Why: the Atari preprocessing resizes every 210x160 frame to 84x84 with
``PIL.Image.resize(..., BILINEAR)`` (the observations the agents are trained on), and that
resize costs about as much as emulating one raw frame, while between two agent steps only a
few rows and columns of an Atari screen change (Montezuma's Revenge: ~30 rows, ~40 columns).

Pillow resizes in two separable passes (``libImaging/Resample.c``, 8 bits per channel): a
horizontal pass of every source row with the triangle filter widened by the downscale factor,
its coefficients normalised and rounded to 22-bit fixed point, the sums rounded back to uint8;
then the same vertical pass over that result. :class:`IncrementalBilinearResize` does that
integer arithmetic in numpy (as float64 matrix products: every product and partial sum is an
integer below 2**31, so exact in any summation order), keeping both passes' results between
frames and recomputing the horizontal pass on the changed rows (only the output columns that
read a changed column) and the vertical pass on the output rows that read a recomputed row. The result is Pillow's, bit
for bit: at construction the object checks itself against ``Image.resize`` on test frames and,
should they ever disagree (a Pillow that resamples differently), resizes every frame with PIL
(``exact`` is then False).

Example:
    >>> import numpy as np
    >>> resize = IncrementalBilinearResize((210, 160), 84)
    >>> frame = np.random.default_rng(0).integers(0, 256, (210, 160), dtype=np.uint8)
    >>> bool(np.array_equal(resize(frame), pil_bilinear(frame, 84)))
    True
"""
from __future__ import annotations

import math

import numpy as np
from PIL import Image

__all__ = ["IncrementalBilinearResize", "pil_bilinear"]

PRECISION_BITS = 32 - 8 - 2  # Pillow's fixed point for 8-bit images
_HALF = 1 << (PRECISION_BITS - 1)


def pil_bilinear(frame: np.ndarray, size: int) -> np.ndarray:
    """``PIL.Image.resize((size, size), BILINEAR)`` of a uint8 ``[H, W]`` frame (a fresh array)."""
    return np.array(Image.fromarray(frame).resize((size, size), Image.Resampling.BILINEAR), dtype=np.uint8)


def _coefficients(in_size: int, out_size: int):
    """Pillow's ``precompute_coeffs`` + ``normalize_coeffs_8bpc`` for the bilinear filter.

    Returns ``(index [out, K], weight int32 [out, K], first [out], count [out])``: output
    ``o`` is ``sum_k in[index[o, k]] * weight[o, k]`` (padding taps have weight 0) and reads
    inputs ``first[o] .. first[o] + count[o] - 1``.
    """
    scale = in_size / out_size
    filterscale = max(scale, 1.0)
    support = 1.0 * filterscale  # the bilinear filter's support is 1
    ksize = int(math.ceil(support)) * 2 + 1
    index = np.zeros((out_size, ksize), np.intp)
    weight = np.zeros((out_size, ksize), np.int64)
    first = np.zeros(out_size, np.intp)
    count = np.zeros(out_size, np.intp)
    ss = 1.0 / filterscale
    for xx in range(out_size):
        center = (xx + 0.5) * scale
        xmin = max(int(center - support + 0.5), 0)
        xmax = min(int(center + support + 0.5), in_size) - xmin
        k = []
        for x in range(xmax):
            t = abs((x + xmin - center + 0.5) * ss)
            k.append(1.0 - t if t < 1.0 else 0.0)
        ww = sum(k)
        if ww != 0.0:
            k = [v / ww for v in k]
        for x in range(xmax):
            index[xx, x] = xmin + x
            scaled = k[x] * (1 << PRECISION_BITS)
            weight[xx, x] = int(0.5 + scaled) if k[x] >= 0 else int(-0.5 + scaled)
        index[xx, xmax:] = xmin
        first[xx], count[xx] = xmin, xmax
    return index, weight.astype(np.int32), first, count


_SCALE = 2.0 ** -PRECISION_BITS


def _round8(acc: np.ndarray) -> np.ndarray:
    """Pillow's ``clip8(half + sum)`` of the sums held as ``acc = sum * 2**-bits`` in float64, to uint8.

    The weights are stored times ``2**-bits`` (exact: a power of two), so ``acc`` is exact for
    integer sums below ``2**31`` and ``(sum + half) >> bits == floor(acc + 0.5)``, which the cast
    of the non-negative ``acc + 0.5`` computes; the clip never acts (``_no_clip``).
    """
    acc += 0.5
    return acc.astype(np.uint8)


def _dense(index: np.ndarray, weight: np.ndarray, in_size: int) -> np.ndarray:
    """The ``[out, in]`` float64 matrix of the integer filter weights."""
    out = np.zeros((index.shape[0], in_size))
    for o in range(index.shape[0]):
        for i, w in zip(index[o], weight[o]):
            out[o, i] += w
    return out


class IncrementalBilinearResize:
    """Bit-exact ``PIL.Image.resize((size, size), BILINEAR)`` of a stream of uint8 frames.

    Args:
        in_shape: ``(height, width)`` of the frames.
        size: side of the square output.

    Calling it with a frame returns the resized frame: the object's own buffer, overwritten
    by the next call (copy it to keep it). :meth:`invalidate` forgets the previous frame.
    """

    def __init__(self, in_shape, size: int):
        self.height, self.width = (int(v) for v in in_shape)
        self.size = int(size)
        h_index, h_weight, h_first, h_count = _coefficients(self.width, self.size)
        v_index, v_weight, v_first, v_count = _coefficients(self.height, self.size)
        # output columns [col_lo[c], col_hi[c]] read source column c (the windows are monotonic)
        cols = np.arange(self.width)
        self._col_lo = np.searchsorted(h_first + h_count - 1, cols, side="left")
        self._col_hi = np.searchsorted(h_first, cols, side="right") - 1
        # the vertical pass reads horizontal-pass rows row_first .. row_last - 1 only
        self._row_first, self._row_last = int(v_first[0]), int(v_first[-1] + v_count[-1])
        rows = self._row_last - self._row_first
        self._uses = np.zeros((rows, self.size), bool)  # [r, o]: output row o reads row r
        for o in range(self.size):
            self._uses[v_first[o] - self._row_first:v_first[o] - self._row_first + v_count[o], o] = True
        # dense weights: horizontal [W, out] (rows @ this), vertical [out, rows] (this @ tmp)
        self._h_dense = np.ascontiguousarray(_dense(h_index, h_weight, self.width).T) * _SCALE
        self._v_dense = _dense(v_index - self._row_first, v_weight, rows) * _SCALE
        # source columns [h_src_lo[c], h_src_hi[c]) feed output column c; rows likewise
        self._h_src_lo, self._h_src_hi = h_first, h_first + h_count
        self._v_src_lo, self._v_src_hi = v_first - self._row_first, v_first - self._row_first + v_count
        self.exact = self._no_clip(h_weight) and self._no_clip(v_weight)
        self._prev = np.zeros((rows, self.width), np.uint8)
        self._tmp = np.zeros((rows, self.size), np.uint8)
        self._out = np.zeros((self.size, self.size), np.uint8)
        self._valid = False
        self._words = self.width % 8 == 0  # compare rows as uint64 words
        if self.exact:
            self.exact = self._self_check()

    @staticmethod
    def _no_clip(weight: np.ndarray) -> bool:
        """Non-negative weights whose sums keep ``(255 * sum + half) >> bits`` <= 255: Pillow's
        clip to 0..255 never acts, and int32 never overflows."""
        sums = weight.astype(np.int64).sum(1)
        return bool((weight >= 0).all() and (255 * sums + _HALF < (256 << PRECISION_BITS)).all())

    def invalidate(self) -> None:
        self._valid = False

    # ---------------------------------------------------------------- passes
    def _horizontal(self, rows: np.ndarray, c_lo: int, c_hi: int) -> np.ndarray:
        """uint8 horizontal pass of source ``rows`` [k, W] for output columns c_lo .. c_hi - 1."""
        s_lo, s_hi = int(self._h_src_lo[c_lo]), int(self._h_src_hi[c_hi - 1])
        return _round8(rows[:, s_lo:s_hi].astype(np.float64) @ self._h_dense[s_lo:s_hi, c_lo:c_hi])

    def _vertical(self, out_rows: np.ndarray, c_lo: int, c_hi: int) -> np.ndarray:
        """uint8 vertical pass of output rows ``out_rows`` (sorted), columns c_lo .. c_hi - 1."""
        r_lo, r_hi = int(self._v_src_lo[out_rows[0]]), int(self._v_src_hi[out_rows[-1]])
        taps = self._tmp[r_lo:r_hi, c_lo:c_hi].astype(np.float64)
        return _round8(self._v_dense[out_rows, r_lo:r_hi] @ taps)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        if frame.shape != (self.height, self.width) or frame.dtype != np.uint8:
            raise ValueError(f"IncrementalBilinearResize: expected uint8 {(self.height, self.width)}, "
                             f"got {frame.dtype} {tuple(frame.shape)}")
        if not self.exact:
            self._out[:] = pil_bilinear(frame, self.size)
            return self._out
        src = frame[self._row_first:self._row_last]
        if not self._valid:
            self._tmp[:] = self._horizontal(src, 0, self.size)
            self._out[:] = self._vertical(np.arange(self.size), 0, self.size)
            self._prev[:] = src
            self._valid = True
            return self._out
        if self._words and src.flags.c_contiguous:
            rows = np.flatnonzero((src.view(np.uint64) != self._prev.view(np.uint64)).any(1))
        else:
            rows = np.flatnonzero((src != self._prev).any(1))
        if not rows.size:
            return self._out
        new = src[rows]
        cols = np.flatnonzero((new != self._prev[rows]).any(0))
        # horizontal pass: changed rows x the output columns that read a changed column
        c_lo, c_hi = int(self._col_lo[cols[0]]), int(self._col_hi[cols[-1]]) + 1
        self._tmp[rows, c_lo:c_hi] = self._horizontal(new, c_lo, c_hi)
        # vertical pass: the output rows that read a changed row, the same columns
        out_rows = np.flatnonzero(self._uses[rows].any(0))
        self._out[out_rows, c_lo:c_hi] = self._vertical(out_rows, c_lo, c_hi)
        self._prev[rows] = new
        return self._out

    # ---------------------------------------------------------------- self-check
    def _self_check(self) -> bool:
        rng = np.random.default_rng(0)
        h, w = self.height, self.width
        frames = [rng.integers(0, 256, (h, w), dtype=np.uint8)]
        for rows, cols in (((0, 1), (0, w)), ((h - 1, h), (w - 3, w)), ((h // 3, h // 3 + 7), (0, 5)),
                           ((5, h - 5), (w // 2, w // 2 + 1)), ((h // 2, h // 2 + 30), (10, w - 10))):
            f = frames[-1].copy()
            f[rows[0]:rows[1], cols[0]:cols[1]] = rng.integers(0, 256, (rows[1] - rows[0], cols[1] - cols[0]))
            frames.append(f)
        frames.append((rng.random((h, w)) < 0.5).astype(np.uint8) * 255)
        frames.append(np.full((h, w), 255, np.uint8))
        try:
            return all(np.array_equal(self(f), pil_bilinear(f, self.size)) for f in frames)
        finally:
            self._valid = False
