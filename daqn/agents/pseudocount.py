"""CTS-like pixel density model and pseudo-counts (the IM baseline, Bellemare et al. 2016).

The density model is location dependent and factorised over pixels: every pixel
position has its own statistics and is predicted from its L-shaped context
(left, up-left, up, up-right; a padding symbol outside the frame).

Estimator (what CTS does on one path of its context tree): for each pixel we
walk the nested contexts of depth 0..4 (the first d context symbols, nearest
first: left, up, up-left, up-right). Every node keeps a Dirichlet(prior)
estimator (KT when prior = 0.5; default a sparse 0.01) over the ``levels``
symbols and a weight ``w``; the prediction is the recursive mixture

    P_4 = KT_4,   P_d = w_d * KT_d + (1 - w_d) * P_{d+1}   (d = 3..0)

After seeing symbol x the weight takes its Bayesian posterior
``w * KT_d(x) / P_d(x)`` and then a switching step
``w <- (1 - a) w + a (1 - w)`` with rate ``a = 1 / (n + 3)`` (n = earlier visits
of the node), as in context-tree switching (Veness et al. 2012). Each P_d is a mixture
of normalised distributions, so the model is exactly normalised. Shallow nodes
give fast generalisation, deep nodes sharp predictions once data exists.

Memory: at depth d each (region, pixel) has ``(levels+1)**d`` contexts; a depth
with more than ``rows_per_pixel`` contexts is hashed into ``rows_per_pixel`` rows
of that pixel (collisions merge statistics of contexts of the same pixel, which
keeps normalisation; the nodes of one frame never collide). Each row costs
``8 * (levels + 2)`` bytes (float64 counts, total, weight); see
``PixelDensityModel.nbytes``. Defaults for 42x42x8 (depths 0-1 exact, 2-4 hashed
into 64 rows per pixel): 28.5 MB per region.

``regions`` makes the model room aware: region r (e.g. the grid-world room
index) has its own statistics, so identical-looking rooms do not collide.

Pseudo-count calibration (measured, see tests/test_pseudocount.py): on grid
frames that differ in one cell (the agent) the pseudo-count of a frame seen n
times among others is 0.62n..0.92n for n = 1..50. When m pixels are unique to a
frame (e.g. a 4x3 sprite), a factorised model gives roughly N ~ n / m: it
underestimates, which is the factorisation the seed paper criticises.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

__all__ = [
    "PixelDensityModel",
    "PseudoCounter",
    "atari_symbols",
    "grid_symbols",
    "GRID_LEVELS",
]

_CONTEXT_DEPTH = 4
_HASH_MULT = 2654435761  # Knuth multiplicative hash constant


class PixelDensityModel:
    """Sequential density model over frames of small integer symbols.

    Args:
        shape: (H, W) of the symbol frame.
        levels: number of symbols; frames hold ints in [0, levels).
        regions: number of separate sub-models (e.g. rooms); default 1.
        rows_per_pixel: node rows each (region, pixel) gets at one depth; a depth with more
            contexts than this is hashed into that many rows (so the nodes of one frame never
            share a row, and the update is exact).
        prior: Dirichlet pseudo-count per symbol of every node estimator (0.5 = KT). The
            default 0.01 is a sparse prior: a node that has seen a symbol once already
            predicts it well, which keeps the pseudo-count of a repeated frame close to its
            true count (KT underestimates it ~10x on grid frames; see the module docstring).

    Example:
        >>> m = PixelDensityModel((2, 2), levels=2)
        >>> lp, lp2 = m.log_prob_and_update(np.zeros((2, 2), dtype=np.int64))
        >>> lp2 > lp
        True
    """

    def __init__(
        self, shape=(42, 42), levels: int = 8, regions: int = 1, rows_per_pixel: int = 64, prior: float = 0.01
    ):
        if len(shape) != 2 or min(shape) < 1:
            raise ValueError(f"PixelDensityModel: shape must be (H, W) with H, W >= 1, got {shape}")
        if levels < 2:
            raise ValueError(f"PixelDensityModel: levels must be >= 2, got {levels}")
        if regions < 1:
            raise ValueError(f"PixelDensityModel: regions must be >= 1, got {regions}")
        if not prior > 0:
            raise ValueError(f"PixelDensityModel: prior must be > 0, got {prior}")
        if rows_per_pixel < 1 or rows_per_pixel & (rows_per_pixel - 1):
            raise ValueError(f"PixelDensityModel: rows_per_pixel must be a power of 2, got {rows_per_pixel}")
        self.shape = (int(shape[0]), int(shape[1]))
        self.levels = int(levels)
        self.regions = int(regions)
        self.rows_per_pixel = int(rows_per_pixel)
        self.prior = float(prior)
        self.num_pixels = self.shape[0] * self.shape[1]
        self._base = self.levels + 1  # context alphabet: symbols + padding
        contexts = [self._base**d for d in range(_CONTEXT_DEPTH + 1)]
        self._hashed = [c > self.rows_per_pixel for c in contexts]
        self._slot_rows = [min(c, self.rows_per_pixel) for c in contexts]
        slots = self.regions * self.num_pixels
        offsets = np.cumsum([0] + [slots * r for r in self._slot_rows])
        self._offsets = offsets[:-1]
        # one flat float64 table, row = [counts (levels), total, weight]; depth d owns rows
        # offsets[d] .. offsets[d+1]-1, so all 5 depths are gathered with one fancy index
        self._width = self.levels + 2
        self.table = np.zeros((int(offsets[-1]), self._width), dtype=np.float64)
        self.table[:, self.levels + 1] = 0.5  # prior weight of "stop at this depth"
        self.frames_seen = 0
        self._pixel_ids = np.arange(self.num_pixels, dtype=np.int64)
        self._pad = np.full((self.shape[0] + 1, self.shape[1] + 2), self.levels, dtype=np.int64)
        self._first_hashed = next((d for d, h in enumerate(self._hashed) if h), _CONTEXT_DEPTH + 1)
        self._hash_salt = np.arange(self._first_hashed, _CONTEXT_DEPTH + 1, dtype=np.int64)[:, None]
        self._local_buf = np.empty((_CONTEXT_DEPTH + 1, self.num_pixels), dtype=np.int64)
        # flat index of the start of each (pixel, depth) slot in region 0, and per-region stride
        slot_rows = np.array(self._slot_rows, dtype=np.int64)[:, None]
        self._row_width = np.full((_CONTEXT_DEPTH + 1, 1), self._width, dtype=np.int64)
        self._slot_index = (self._offsets[:, None] + self._pixel_ids[None] * slot_rows) * self._width
        self._region_stride = self.num_pixels * slot_rows * self._width

    @property
    def nbytes(self) -> int:
        """Bytes held by the node table."""
        return int(self.table.nbytes)

    def _check_frame(self, frame, region: int) -> np.ndarray:
        if isinstance(frame, torch.Tensor):
            frame = frame.detach().cpu().numpy()
        frame = np.asarray(frame)
        if frame.shape != self.shape:
            raise ValueError(f"PixelDensityModel: frame shape {frame.shape} != model shape {self.shape}")
        if not np.issubdtype(frame.dtype, np.integer):
            raise TypeError(f"PixelDensityModel: frame must hold integer symbols, got dtype {frame.dtype}")
        lo, hi = int(frame.min()), int(frame.max())
        if lo < 0 or hi >= self.levels:
            raise ValueError(f"PixelDensityModel: symbols must lie in [0, {self.levels}), got [{lo}, {hi}]")
        if not 0 <= int(region) < self.regions:
            raise ValueError(f"PixelDensityModel: region {region} outside [0, {self.regions})")
        return frame

    def _count_index(self, frame: np.ndarray, region: int) -> np.ndarray:
        """Flat table index of the row of every pixel's node at depths 0..4: int64 [5, H*W]."""
        h, w = self.shape
        pad = self._pad
        pad[1:, 1 : w + 1] = frame
        # context symbols, nearest first: left, up, up-left, up-right
        context = np.stack((pad[1:, 0:w], pad[0:h, 1 : w + 1], pad[0:h, 0:w], pad[0:h, 2 : w + 2]))
        context = context.reshape(_CONTEXT_DEPTH, -1)
        local = self._local_buf  # node of each pixel within its slot, per depth
        local[0] = 0
        for d in range(1, _CONTEXT_DEPTH + 1):
            np.multiply(local[d - 1], self._base, out=local[d])
            local[d] += context[d - 1]
        if self._first_hashed <= _CONTEXT_DEPTH:  # hashed depths are the deepest ones
            # multiplicative hash, salted by depth; ctx < 9**4 so int64 never overflows
            deep = local[self._first_hashed :]
            deep += self._hash_salt
            deep *= _HASH_MULT
            deep >>= 16
            deep &= self.rows_per_pixel - 1
        index = local * self._row_width
        index += self._slot_index
        if region:
            index += region * self._region_stride
        return index

    # ---------------------------------------------------------------- prediction
    def _evaluate(self, frame, region: int, commit: bool) -> tuple[float, float]:
        """log rho and log rho' of `frame`; writes the update into the table when `commit`."""
        frame = self._check_frame(frame, region)
        symbols = frame.reshape(-1).astype(np.int64, copy=False)
        levels, prior = self.levels, self.prior
        prior_mass = prior * levels
        base = self._count_index(frame, region)  # [5, P], start of each node's row
        flat = self.table.reshape(-1)
        count_idx = base + symbols
        total_idx = base + levels
        weight_idx = total_idx[:_CONTEXT_DEPTH] + 1
        count = flat[count_idx]
        total = flat[total_idx]
        weight = flat[weight_idx]
        denom = total + prior_mass
        kt = (count + prior) / denom
        new_kt = (count + (1.0 + prior)) / (denom + 1.0)
        stay = weight * kt[:_CONTEXT_DEPTH]  # w_d * KT_d
        keep = 1.0 - weight
        # mixture probability per depth, from the leaf (depth 4) up to the root (depth 0)
        mix = np.empty_like(kt)
        mix[_CONTEXT_DEPTH] = kt[_CONTEXT_DEPTH]
        for d in range(_CONTEXT_DEPTH - 1, -1, -1):
            np.multiply(keep[d], mix[d + 1], out=mix[d])
            mix[d] += stay[d]
        # Bayesian posterior of "stop here", then switching with rate 1/(n+3), n = earlier visits
        posterior = stay / mix[:_CONTEXT_DEPTH]
        new_weight = posterior + (1.0 - 2.0 * posterior) / (total[:_CONTEXT_DEPTH] + 3.0)
        new_stay = new_weight * new_kt[:_CONTEXT_DEPTH]
        new_keep = 1.0 - new_weight
        new_mix = new_kt[_CONTEXT_DEPTH]
        for d in range(_CONTEXT_DEPTH - 1, -1, -1):
            new_mix = new_keep[d] * new_mix
            new_mix += new_stay[d]
        log_rho = float(np.log(mix[0]).sum())
        gain = float(np.log(new_mix / mix[0]).sum())
        if commit:
            # rows are unique within a frame (one per pixel and depth), so buffered += is exact
            flat[count_idx] = count + 1.0
            flat[total_idx] = total + 1.0
            flat[weight_idx] = new_weight
            self.frames_seen += 1
        return log_rho, log_rho + gain

    def log_prob(self, frame, region: int = 0) -> float:
        """log rho(frame) under the current model (natural log, no update)."""
        return self._evaluate(frame, region, commit=False)[0]

    def update(self, frame, region: int = 0) -> None:
        """Add one observation of `frame` to the model."""
        self._evaluate(frame, region, commit=True)

    def log_prob_and_update(self, frame, region: int = 0, commit: bool = True) -> tuple[float, float]:
        """(log rho, log rho'): probability of `frame` before and after updating on it.

        With ``commit=False`` rho' is computed but the model is left unchanged (frozen model).
        """
        return self._evaluate(frame, region, commit)

    # --------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        return {
            "shape": self.shape,
            "levels": self.levels,
            "regions": self.regions,
            "rows_per_pixel": self.rows_per_pixel,
            "frames_seen": self.frames_seen,
            "table": torch.from_numpy(self.table.copy()),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("shape", "levels", "regions", "rows_per_pixel"):
            if tuple(np.atleast_1d(state[name])) != tuple(np.atleast_1d(getattr(self, name))):
                raise ValueError(
                    f"PixelDensityModel.load_state_dict: {name}={state[name]} does not match "
                    f"this model's {getattr(self, name)}"
                )
        table = np.asarray(state["table"], dtype=np.float64)
        if table.shape != self.table.shape:
            raise ValueError(
                f"PixelDensityModel.load_state_dict: table shape {table.shape} != {self.table.shape}"
            )
        self.table = table.copy()
        self.frames_seen = int(state["frames_seen"])


# ---------------------------------------------------------------------- symbols
GRID_LEVELS = 12
"""Codes of `grid_symbols`: 6 cell contents (empty, wall, key, door, trap, agent) x status bit."""

# plane order of the grid observation: wall, key, door, trap, agent, status
_GRID_PRIORITY = (4, 1, 2, 3, 0)  # agent > key > door > trap > wall when planes overlap


def atari_symbols(frame, levels: int = 8) -> np.ndarray:
    """84x84 uint8 grey frame (or a [k,84,84] stack: last frame) -> 42x42 codes in [0, levels).

    2x2 average pooling then uniform quantisation, as in Bellemare et al. (2016).
    """
    if isinstance(frame, torch.Tensor):
        frame = frame.detach().cpu().numpy()
    frame = np.asarray(frame)
    if frame.ndim == 3:
        frame = frame[-1]
    if frame.ndim != 2 or frame.shape[0] % 2 or frame.shape[1] % 2:
        raise ValueError(f"atari_symbols: expected an even-sized [H,W] or [k,H,W] frame, got {frame.shape}")
    if frame.dtype != np.uint8:
        raise TypeError(f"atari_symbols: expected a uint8 frame, got dtype {frame.dtype}")
    # 2x2 sum (0..1020), then sum * levels / 1024 = mean * levels / 256
    pooled = frame[0::2, 0::2].astype(np.int64)
    pooled += frame[1::2, 0::2]
    pooled += frame[0::2, 1::2]
    pooled += frame[1::2, 1::2]
    pooled *= levels
    pooled >>= 10
    return pooled


def grid_symbols(planes) -> np.ndarray:
    """Grid planes uint8 [6,H,W] (wall, key, door, trap, agent, status) -> codes [H,W] in [0, 12).

    code = content + 6 * status, content 0 = empty, 1..5 = wall, key, door, trap, agent
    (agent wins when planes overlap, then key, door, trap, wall).
    """
    if isinstance(planes, torch.Tensor):
        planes = planes.detach().cpu().numpy()
    planes = np.asarray(planes)
    if planes.ndim != 3 or planes.shape[0] != 6:
        raise ValueError(f"grid_symbols: expected [6,H,W] planes, got shape {planes.shape}")
    content = np.zeros(planes.shape[1:], dtype=np.int64)
    for plane in reversed(_GRID_PRIORITY):  # lowest priority first, later writes win
        content[planes[plane] != 0] = plane + 1
    return content + 6 * (planes[5] != 0)


# ---------------------------------------------------------------- pseudo-counts
class PseudoCounter:
    """Pseudo-count N and exploration bonus beta (N + 0.01)^-1/2 from a density model.

    N = rho (1 - rho') / (rho' - rho) is evaluated as ``(1 - rho') / expm1(log rho' - log rho)``,
    exact and stable when rho is tiny (e.g. rho ~ e^-3000 for a 42x42 frame). When rho' <= rho (the model did not learn from the
    frame) N = +inf and the bonus is 0.

    Args:
        model: a `PixelDensityModel` (or anything with `log_prob` / `log_prob_and_update`).
        beta: bonus scale (0.05 in Bellemare et al. 2016).
        preprocess: observation -> symbol frame for the model (default: identity).

    Example:
        >>> pc = PseudoCounter(PixelDensityModel((42, 42), 8), preprocess=atari_symbols)
        >>> bonus = pc.bonus(np.zeros((84, 84), dtype=np.uint8))
    """

    def __init__(self, model: PixelDensityModel, beta: float = 0.05, preprocess: Callable | None = None):
        if beta < 0:
            raise ValueError(f"PseudoCounter: beta must be >= 0, got {beta}")
        self.model = model
        self.beta = float(beta)
        self.preprocess = preprocess if preprocess is not None else (lambda obs: obs)

    @staticmethod
    def pseudo_count(log_rho: float, log_rho_prime: float) -> float:
        """N from log probabilities before/after the update (+inf if rho' <= rho)."""
        gain = log_rho_prime - log_rho
        if not gain > 0.0:
            return math.inf
        # (1 - rho') / (e^gain - 1), written with e^-gain so a huge gain gives N -> 0, not overflow
        return -math.expm1(min(log_rho_prime, 0.0)) * math.exp(-gain) / -math.expm1(-gain)

    def bonus_from_count(self, count: float) -> float:
        return 0.0 if math.isinf(count) else self.beta / math.sqrt(count + 0.01)

    def count(self, observation, region: int = 0, update: bool = True) -> float:
        """Pseudo-count of `observation`; updates the model unless `update=False`.

        With update=False the count is what the model would report, but its statistics stay
        unchanged (evaluation).
        """
        frame = self.preprocess(observation)
        return self.pseudo_count(*self.model.log_prob_and_update(frame, region, commit=update))

    def bonus(self, observation, region: int = 0, update: bool = True) -> float:
        """Exploration bonus beta (N + 0.01)^-1/2 of `observation`."""
        return self.bonus_from_count(self.count(observation, region, update))

    def state_dict(self) -> dict:
        return {"beta": self.beta, "model": self.model.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.beta = float(state["beta"])
        self.model.load_state_dict(state["model"])
