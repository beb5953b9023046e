"""Projection: the expert state projection F mapping a true state to an abstract state.

A projection is a *pure function* of one unbatched true state, given as the
plain numpy values the environment puts in its gymnasium ``info`` dict. Being
pure matters: the oracle L0 searches by ``set_state`` + ``current_info()`` and
the planner may evaluate predicates on hypothetical abstract states.
"""
from __future__ import annotations

import abc
from typing import Mapping

import numpy as np

from daqn.abstraction.spec import AbstractionSpec

__all__ = ["Projection"]


class Projection(abc.ABC):
    """Base class for projections F (subclass it to bring your own abstraction).

    Subclasses set ``spec`` (an :class:`AbstractionSpec`) and ``info_keys``
    (``{info_key: TensorSpec}`` for the true-state entries of the env ``info``
    dict the projection reads; ``make_env`` installs an info reader for them)
    and implement :meth:`project`.

    Example:
        >>> import numpy as np, torch
        >>> from torchrl.data import Unbounded
        >>> class RoomOnly(Projection):
        ...     def __init__(self, num_rooms=4):
        ...         self.spec = AbstractionSpec([("room", num_rooms)], [])
        ...         self.info_keys = {"room": Unbounded((), dtype=torch.int64)}
        ...     def project(self, info):
        ...         return np.array([int(info["room"])]), np.zeros(0, dtype=bool)
        >>> RoomOnly()(dict(room=np.int64(2)))
        (array([2]), array([], dtype=bool))
    """

    spec: AbstractionSpec
    info_keys: dict

    @abc.abstractmethod
    def project(self, info: Mapping[str, np.ndarray]) -> tuple:
        """Return ``(abstract int64 [N], predicates bool [M])`` for ONE true state."""

    def predicates(self, abstract) -> np.ndarray:
        """Predicates as a function of an abstract state alone (override when known).

        The default raises: a projection whose predicates need the true state cannot
        evaluate them on hypothetical abstract states.
        """
        raise NotImplementedError(f"{type(self).__name__} does not define predicates(abstract)")

    def __call__(self, info: Mapping[str, np.ndarray]) -> tuple:
        """``project`` followed by dtype/shape/domain checks (raises ``ValueError``)."""
        return checked_projection(self, info)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec!r})"


def checked_projection(projection, info: Mapping) -> tuple:
    """Run ``projection.project(info)`` and validate its output against ``projection.spec``.

    Returns numpy ``(int64 [N], bool [M])``. Raises ``ValueError`` naming the projection,
    the attribute and the value when the abstract state leaves its domain (never clips).
    """
    name = type(projection).__name__
    out = projection.project(info)
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"{name}.project must return (abstract, predicates), got {type(out).__name__}")
    abstract, preds = np.asarray(out[0]), np.asarray(out[1])
    spec = projection.spec
    spec.validate(abstract.reshape(-1) if abstract.ndim else abstract, where=f"{name}.project")
    if abstract.shape != (spec.num_attributes,):
        raise ValueError(f"{name}.project: abstract must have shape ({spec.num_attributes},), got {abstract.shape}")
    if preds.shape != (spec.num_predicates,):
        raise ValueError(
            f"{name}.project: predicates must have shape ({spec.num_predicates},) "
            f"({spec.predicate_names}), got {preds.shape}"
        )
    if preds.dtype != np.bool_:
        if not np.isin(preds, (0, 1)).all():
            raise ValueError(f"{name}.project: predicates must be boolean, got values {preds.tolist()}")
        preds = preds.astype(bool)
    return abstract.astype(np.int64), preds
