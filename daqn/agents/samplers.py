"""Option-balanced sampler: draw an option uniformly among those present, then one of its transitions.

Why: with uniform replay, a rarely executed option (e.g. a door opening reached once per hundred
explore steps) is almost never replayed and its head learns slowly. Balancing over options gives
each head an equal share of the batch. Uniform replay (the paper's choice) stays the default.
"""
from __future__ import annotations

from typing import Any

import torch
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

__all__ = ["OptionBalancedSampler"]


class OptionBalancedSampler(Sampler):
    """TorchRL sampler balancing over the values of an integer column (default ``"option"``).

    The per-option index is rebuilt lazily after writes (one stable sort of the option column).

    Args:
        option_key: key of the int column in the storage.

    Example:
        >>> from torchrl.data import TensorDictReplayBuffer, LazyTensorStorage
        >>> from tensordict import TensorDict
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10),
        ...     sampler=OptionBalancedSampler(), batch_size=4)
        >>> _ = rb.extend(TensorDict({"option": torch.tensor([0, 0, 0, 1])}, [4]))
        >>> rb.sample()["option"].shape
        torch.Size([4])
    """

    requires_shared_state = False

    def __init__(self, option_key: str = "option") -> None:
        self.option_key = option_key
        self._dirty = True
        self._order: torch.Tensor | None = None
        self._values: torch.Tensor | None = None
        self._starts: torch.Tensor | None = None
        self._counts: torch.Tensor | None = None

    def extend(self, index: torch.Tensor) -> None:
        self._dirty = True

    def add(self, index: int) -> None:
        self._dirty = True

    def _rebuild(self, storage: Storage) -> None:
        n = len(storage)
        column = torch.as_tensor(storage._storage[self.option_key][:n]).to(torch.int64)
        self._order = torch.argsort(column, stable=True)
        self._values, self._counts = torch.unique_consecutive(
            column[self._order], return_counts=True
        )
        self._starts = torch.cumsum(self._counts, 0) - self._counts
        self._dirty = False

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        if len(storage) == 0:
            raise RuntimeError("OptionBalancedSampler: cannot sample from an empty storage")
        if self._dirty:
            self._rebuild(storage)
        which = torch.randint(len(self._values), (batch_size,), generator=self._rng)
        rank = (
            torch.rand(batch_size, generator=self._rng) * self._counts[which]
        ).long().clamp_max(self._counts[which] - 1)
        return self._order[self._starts[which] + rank], {}

    def options_present(self, storage: Storage) -> torch.Tensor:
        """Distinct option values currently in ``storage``."""
        if self._dirty:
            self._rebuild(storage)
        return self._values.clone()

    def _empty(self) -> None:
        self._dirty = True

    def dumps(self, path) -> None:  # stateless: the index is rebuilt from the storage
        return

    def loads(self, path) -> None:
        self._dirty = True

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._dirty = True

    def __repr__(self) -> str:
        return f"{type(self).__name__}(option_key={self.option_key!r})"
