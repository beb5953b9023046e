"""Ring of single frames, each stored once, with back-links to rebuild frame stacks.

Why: an Atari transition with a 4-frame stack and its next observation holds 8 frames, but
consecutive transitions of one env stream share 7 of them. Storing each new frame once (plus
a 4-byte link to the previous frame of the same stream) cuts replay memory ~8x. Stacks are
rebuilt at sample time by following the links; at an episode start the link is empty and the
stack is padded by repeating the first frame (TorchRL ``CatFrames(padding="same")``).

Frames are addressed by a *serial*: the running count of frames ever written. Serial ``s``
lives at ring slot ``s % capacity`` and is intact iff ``s >= written - capacity``. This makes
overwrite detection exact without storing a per-frame generation counter.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict

__all__ = ["FrameRing"]


class FrameRing:
    """Fixed-capacity ring of frames with per-frame links to the stream's previous frame.

    Args:
        capacity: number of frame slots.
        frame_shape: shape of one frame, e.g. ``(84, 84)`` or ``(6, H, W)``.
        storage: ``"memory"`` (a ``TensorDict`` in RAM) or ``"memmap"`` (memory-mapped files in
            ``scratch_dir``, laid out as TorchRL's ``LazyMemmapStorage`` does). The ring owns its
            ``TensorDict``, so reads and writes need no storage internals.
        scratch_dir: folder for memmap files (required for ``"memmap"``).
        dtype: dtype of the frames (``uint8`` for pixels and grid planes; a float observation
            is stored as it comes).

    Example:
        >>> ring = FrameRing(8, (2, 2))
        >>> s = ring.write(torch.zeros(3, 2, 2, dtype=torch.uint8), torch.tensor([0, 1, 1]))
        >>> ring.stack_serials(s[2:], 3).tolist()   # oldest..newest, padded at the start
        [[0, 0, 1, 2]]
    """

    def __init__(
        self,
        capacity: int,
        frame_shape: Sequence[int],
        storage: str = "memory",
        scratch_dir: str | Path | None = None,
        dtype: torch.dtype = torch.uint8,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"FrameRing: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.frame_shape = tuple(int(d) for d in frame_shape)
        self.dtype = dtype
        if storage not in ("memory", "memmap"):
            raise ValueError(f"FrameRing: storage must be 'memory' or 'memmap', got {storage!r}")
        if storage == "memmap" and scratch_dir is None:
            raise ValueError("FrameRing: storage='memmap' needs a scratch_dir")
        # Allocated eagerly (nbytes() is exact before the first write), untouched pages stay
        # virtual as in LazyTensorStorage / LazyMemmapStorage; slot 0 is zeroed as before.
        row = TensorDict({"pixels": torch.zeros(1, *self.frame_shape, dtype=dtype),
                          "prev_delta": torch.zeros(1, dtype=torch.int32)}, [1])
        if storage == "memory":
            data = torch.empty_like(row.expand(self.capacity))
        else:
            data = row.expand(self.capacity).memmap_like(prefix=str(scratch_dir), existsok=False)
        data[:1] = row
        self._data = data
        self.written = 0  # serial of the next frame to write

    def write(self, frames: torch.Tensor, prev_delta: torch.Tensor) -> torch.Tensor:
        """Append ``frames`` [N, *frame_shape] (of the ring's dtype); return their serials (int64 [N]).

        ``prev_delta[i]`` is ``serial_i - serial(previous frame of the same stream)``, or 0 when
        frame i starts an episode (no predecessor).
        """
        n = frames.shape[0]
        if tuple(frames.shape[1:]) != self.frame_shape:
            raise ValueError(
                f"FrameRing.write: frames have shape {tuple(frames.shape[1:])}, "
                f"expected {self.frame_shape}"
            )
        if frames.dtype != self.dtype:
            raise TypeError(f"FrameRing.write: frames must be {self.dtype}, got {frames.dtype}")
        if n > self.capacity:
            raise ValueError(
                f"FrameRing.write: {n} frames in one write exceed the ring capacity {self.capacity}"
            )
        serials = torch.arange(self.written, self.written + n, dtype=torch.int64)
        self._data[serials % self.capacity] = TensorDict(
            {"pixels": frames, "prev_delta": prev_delta.to(torch.int32)}, [n])
        self.written += n
        return serials

    @property
    def oldest_valid(self) -> int:
        """Smallest serial whose slot has not been overwritten."""
        return max(0, self.written - self.capacity)

    def stack_serials(self, newest: torch.Tensor, depth: int) -> torch.Tensor:
        """Serials of ``newest`` and its ``depth`` predecessors, ordered oldest..newest.

        Returns int64 [N, depth + 1]; a missing predecessor (episode start) repeats the earliest
        frame. Entries are -1 where a needed frame has been overwritten (see :meth:`valid`).
        """
        chain = [newest.to(torch.int64)]
        delta = self._data["prev_delta"]
        oldest = self.oldest_valid
        for _ in range(depth):
            cur = chain[-1]
            ok = cur >= oldest
            d = delta[(cur.clamp_min(0) % self.capacity)].to(torch.int64)
            prev = torch.where(ok, cur - d, torch.full_like(cur, -1))
            chain.append(prev)
        serials = torch.stack(chain[::-1], dim=-1)
        bad = (serials < oldest).any(-1, keepdim=True)
        return torch.where(bad, torch.full_like(serials, -1), serials)

    def valid(self, serials: torch.Tensor) -> torch.Tensor:
        """Bool mask: rows of ``stack_serials`` output whose frames are all intact."""
        return (serials >= 0).all(-1)

    def frames(self, serials: torch.Tensor) -> torch.Tensor:
        """Pixel frames for intact ``serials`` (any shape) -> [*serials.shape, *frame_shape]."""
        if (serials < self.oldest_valid).any() or (serials >= self.written).any():
            raise IndexError("FrameRing.frames: asked for an overwritten or unwritten frame")
        slots = serials.reshape(-1) % self.capacity
        pixels = torch.as_tensor(self._data["pixels"]).view(self.capacity, -1)
        out = pixels.index_select(0, slots)  # ~10x faster than advanced indexing for byte rows
        return out.view(*serials.shape, *self.frame_shape)

    @property
    def filled(self) -> int:
        """Slots written at least once: ``min(written, capacity)`` (slots ``0 .. filled - 1``)."""
        return min(self.written, self.capacity)

    def nbytes(self) -> int:
        """Bytes held by the frame and link tensors (the whole preallocated ring)."""
        return sum(t.numel() * t.element_size() for t in self._data.values(True, True))

    def state_nbytes(self) -> int:
        """Bytes of the tensors :meth:`state_dict` saves (the :attr:`filled` slots)."""
        return self.nbytes() // self.capacity * self.filled

    def state_dict(self) -> dict:
        """The written slots only (all of them once the ring has wrapped): a checkpoint grows
        with the frames seen, not with the capacity. Slots past ``filled`` are never read."""
        n = self.filled
        return {
            "written": self.written,
            "pixels": self._data["pixels"][:n].clone(),  # clone: a view would save the whole ring
            "prev_delta": self._data["prev_delta"][:n].clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Loads :meth:`state_dict`'s written slots, or a whole ring (checkpoints written before
        the state was trimmed)."""
        written = int(state["written"])
        n = state["pixels"].shape[0]
        if (tuple(state["pixels"].shape[1:]) != self.frame_shape
                or n not in (min(written, self.capacity), self.capacity)
                or tuple(state["prev_delta"].shape) != (n,)):
            raise ValueError(
                f"FrameRing.load_state_dict: saved frames {tuple(state['pixels'].shape)} do not "
                f"match capacity {self.capacity} and frame shape {self.frame_shape}"
            )
        self._data["pixels"][:n].copy_(state["pixels"])
        self._data["prev_delta"][:n].copy_(state["prev_delta"])
        self.written = written
