"""Training metrics read off collected batches: episode returns and rooms discovered."""
from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase

from daqn.agents.common import finished_returns


class EpisodeTracker:
    """Accumulates env reward per env stream and records returns of finished episodes.

    Batches are ``[T]`` (one env) or ``[B, T]``; the stream of env ``b`` continues across batches.
    ``room_key`` (when present in the data) feeds the distinct-rooms-ever-entered metric.
    """

    def __init__(self, room_key: str = "room"):
        self.room_key = room_key
        self.running: torch.Tensor | None = None
        self.finished: list[float] = []
        self.rooms: set[int] = set()
        self.frames = 0

    def update(self, batch: TensorDictBase) -> None:
        streams = batch.shape[0] if batch.ndim > 1 else 1
        if self.running is None or self.running.shape[0] != streams:
            self.running = torch.zeros(streams, dtype=torch.float64)
        self.finished += finished_returns(batch, self.running)
        for key in (self.room_key, ("next", self.room_key)):
            rooms = batch.get(key, None)
            if rooms is not None:
                self.rooms.update(torch.unique(rooms).tolist())
        self.frames += batch.numel()

    def drain_returns(self) -> list[float]:
        out, self.finished = self.finished, []
        return out

    def state_dict(self) -> dict:
        return {"rooms": sorted(self.rooms), "frames": self.frames}

    def load_state_dict(self, state: dict) -> None:
        self.rooms = set(state["rooms"])
        self.frames = state["frames"]


class RateMeter:
    """Frames per second over the last interval (wall clock)."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.frames0 = 0

    def rate(self, frames: int) -> float:
        now = time.perf_counter()
        fps = (frames - self.frames0) / max(now - self.t0, 1e-9)
        self.t0, self.frames0 = now, frames
        return fps
