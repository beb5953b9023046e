"""AbstractionSpec: the factored abstract state space of the L1 agent.

An abstract state is a vector of ``N`` small integers, one per *attribute*
(room, sector, keys held, key i collected, ...), plus ``M`` boolean
*predicates* computed from it (paper, "Abstract States and Actions").
L1 actions are attribute differences (``Diff``): the tuple of attributes an
option intends to change, which lets one learned transition generalise over
all values of the untouched attributes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import numpy as np
import torch

__all__ = ["Attribute", "AbstractionSpec", "Diff", "diff_between", "diff_applies", "apply_diff"]

#: A hashable attribute difference: ``((attr_index, from, to), ...)`` sorted by index.
Diff = tuple


def diff_between(start, end, joint: tuple = ()) -> Diff:
    """The paper's Diff(s, s'): ``((i, s_i, s'_i), ...)`` for every attribute that changed.

    ``joint`` lists groups of attribute indices that are one attribute of the paper (room and
    sector make its "location"): when any member changes, every member enters the diff, the
    unchanged ones as ``(i, v, v)``. So "sector 0 -> 2" learnt in room 5 is "location (5, 0) ->
    (5, 2)" and applies to room 5 only, while keys and doors stay factored out of it.
    """
    start = np.asarray(start, dtype=np.int64).reshape(-1)
    end = np.asarray(end, dtype=np.int64).reshape(-1)
    if start.shape != end.shape:
        raise ValueError(f"diff_between: shapes differ, start {start.shape} vs end {end.shape}")
    changed = set(np.flatnonzero(start != end).tolist())
    for group in joint:
        if changed.intersection(group):
            changed.update(group)
    return tuple((int(i), int(start[i]), int(end[i])) for i in sorted(changed))


def diff_applies(state, diff: Diff) -> bool:
    """True when every triple's ``from`` value matches ``state``."""
    return all(int(state[i]) == a for i, a, _ in diff)


def apply_diff(state, diff: Diff) -> tuple:
    """The state after applying ``diff`` (caller checks :func:`diff_applies` first)."""
    out = list(int(v) for v in state)
    for i, _, b in diff:
        out[i] = b
    return tuple(out)


VectorLike = Union[torch.Tensor, np.ndarray, Sequence[int]]


@dataclass(frozen=True)
class Attribute:
    """One factor of the abstract state, taking values ``0 .. size-1``.

    Args:
        name: attribute name, unique within a spec (e.g. ``"room"``).
        size: number of values in the domain (>= 1).
        counter: the value is an amount (keys held): a planner with ``option_diffs=counted``
            reads an option's change of it as "spend one", not "go from 1 to 0"
            (:mod:`daqn.planner.diffs`).
    """

    name: str
    size: int
    counter: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Attribute name must be a non-empty string, got {self.name!r}")
        if int(self.size) != self.size or self.size < 1:
            raise ValueError(f"Attribute {self.name!r}: size must be an integer >= 1, got {self.size!r}")


def _as_int_tuple(s: VectorLike) -> tuple:
    if isinstance(s, torch.Tensor):
        return tuple(int(v) for v in s.reshape(-1).tolist())
    if isinstance(s, np.ndarray):
        return tuple(int(v) for v in s.reshape(-1).tolist())
    return tuple(int(v) for v in s)


class AbstractionSpec:
    """Attributes and predicates of an abstraction, with encode/Diff helpers.

    Args:
        attributes: the attributes in vector order (``Attribute`` or ``(name, size)``).
        predicates: the predicate names in vector order.

    Example:
        >>> spec = AbstractionSpec([Attribute("room", 4), Attribute("keys_held", 2)], ["near_key_0"])
        >>> s = spec.encode({"room": 0, "keys_held": 0})
        >>> s2 = spec.encode([1, 0])
        >>> d = spec.diff(s, s2)
        >>> d
        ((0, 0, 1),)
        >>> spec.apply(s, d)
        (1, 0)
        >>> spec.describe(s2)
        'room=1 keys_held=0'
    """

    def __init__(self, attributes: Sequence[Attribute], predicates: Sequence[str] = ()):
        attrs = []
        for a in attributes:
            if not isinstance(a, Attribute):
                name, size = a
                a = Attribute(name, int(size))
            attrs.append(a)
        names = [a.name for a in attrs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"AbstractionSpec: duplicate attribute names {dup}")
        preds = [str(p) for p in predicates]
        dup = sorted({p for p in preds if preds.count(p) > 1})
        if dup:
            raise ValueError(f"AbstractionSpec: duplicate predicate names {dup}")
        self._attrs = tuple(attrs)
        self._index = {a.name: i for i, a in enumerate(attrs)}
        self._preds = tuple(preds)
        self._sizes = torch.tensor([a.size for a in attrs], dtype=torch.int64)
        self._sizes_np = self._sizes.numpy()

    # ------------------------------------------------------------------ shape
    @property
    def attributes(self) -> list:
        """Attribute names, in vector order."""
        return [a.name for a in self._attrs]

    @property
    def attribute_objects(self) -> tuple:
        return self._attrs

    @property
    def counters(self) -> list:
        """Indices of the counter attributes (``Attribute.counter``)."""
        return [i for i, a in enumerate(self._attrs) if a.counter]

    @property
    def sizes(self) -> list:
        """Domain size of each attribute, in vector order."""
        return [a.size for a in self._attrs]

    @property
    def num_attributes(self) -> int:
        return len(self._attrs)

    @property
    def predicate_names(self) -> list:
        return list(self._preds)

    @property
    def num_predicates(self) -> int:
        return len(self._preds)

    @property
    def num_states(self) -> int:
        """Size of the full product space (an upper bound on reachable states)."""
        return int(np.prod(self.sizes, dtype=np.int64)) if self._attrs else 1

    def index(self, name: str) -> int:
        """Position of attribute ``name`` in the vector."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"Unknown attribute {name!r}; attributes are {self.attributes}") from None

    def __len__(self) -> int:
        return self.num_attributes

    def __repr__(self) -> str:
        attrs = ", ".join(f"{a.name}:{a.size}" for a in self._attrs)
        return f"AbstractionSpec(attributes=[{attrs}], predicates={list(self._preds)})"

    def __eq__(self, other) -> bool:
        return isinstance(other, AbstractionSpec) and self._attrs == other._attrs and self._preds == other._preds

    def __hash__(self) -> int:
        return hash((self._attrs, self._preds))

    # ---------------------------------------------------------- encode/check
    def encode(self, values: Union[Mapping[str, int], VectorLike]) -> torch.Tensor:
        """Build the int64 vector ``[N]`` from a name->value mapping or a sequence.

        Raises ``ValueError`` naming the attribute and value when a value is outside
        its domain, a name is unknown/missing, or the length is wrong. Never clips.
        """
        if isinstance(values, Mapping):
            unknown = sorted(set(values) - set(self._index))
            if unknown:
                raise ValueError(f"encode: unknown attribute(s) {unknown}; attributes are {self.attributes}")
            missing = [n for n in self.attributes if n not in values]
            if missing:
                raise ValueError(f"encode: missing value(s) for attribute(s) {missing}")
            vec = [int(values[n]) for n in self.attributes]
        else:
            vec = list(_as_int_tuple(values))
        out = torch.tensor(vec, dtype=torch.int64).reshape(len(vec))
        self.validate(out)
        return out

    def validate(self, vector: VectorLike, where: str = "") -> None:
        """Check shape ``[..., N]`` and that every value is inside its domain.

        Args:
            vector: one abstract state ``[N]`` or a batch ``[..., N]``.
            where: optional context added to the error message (e.g. the projection name).
        """
        ctx = f" ({where})" if where else ""
        if isinstance(vector, torch.Tensor):
            vector = vector.detach().cpu().numpy()
        t = np.asarray(vector)
        if t.dtype.kind not in "iu":
            raise ValueError(f"abstract state{ctx} must be an integer vector, got dtype {t.dtype}")
        if t.ndim == 0 or t.shape[-1] != self.num_attributes:
            raise ValueError(
                f"abstract state{ctx} must have last dimension {self.num_attributes} "
                f"({self.attributes}), got shape {tuple(t.shape)}"
            )
        bad = (t < 0) | (t >= self._sizes_np)
        if bad.any():
            t, bad = t.reshape(-1, self.num_attributes), bad.reshape(-1, self.num_attributes)
            row, col = (int(i[0]) for i in np.nonzero(bad))
            a = self._attrs[col]
            raise ValueError(
                f"abstract state{ctx}: attribute {a.name!r} has value {int(t[row, col])}, "
                f"outside its domain 0..{a.size - 1}"
            )

    def key(self, s: VectorLike) -> tuple:
        """Compact hashable key of one abstract state (tensor, numpy or tuple)."""
        k = _as_int_tuple(s)
        if len(k) != self.num_attributes:
            raise ValueError(f"key: expected {self.num_attributes} values ({self.attributes}), got {len(k)}")
        return k

    # ------------------------------------------------------------ Diff logic
    def diff(self, s: VectorLike, s2: VectorLike, joint: tuple = ()) -> Diff:
        """The paper's Diff(s, s') of two checked states (:func:`diff_between`)."""
        return diff_between(self.key(s), self.key(s2), joint)

    def apply(self, s: VectorLike, diff: Diff):
        """Apply ``diff`` to ``s``; ``None`` if it does not apply (some ``s[i] != from``)."""
        state = self.key(s)
        for i, _, to in diff:
            if not 0 <= i < self.num_attributes:
                raise ValueError(f"apply: attribute index {i} out of range 0..{self.num_attributes - 1}")
            if not 0 <= to < self._attrs[i].size:
                raise ValueError(
                    f"apply: attribute {self._attrs[i].name!r} target value {to} outside its domain "
                    f"0..{self._attrs[i].size - 1}"
                )
        return apply_diff(state, diff) if diff_applies(state, diff) else None

    def describe(self, s: VectorLike) -> str:
        """Human-readable ``"room=3 sector=1 keys_held=0 ..."`` for logs and graph labels."""
        return " ".join(f"{n}={v}" for n, v in zip(self.attributes, self.key(s)))

    def describe_diff(self, diff: Diff) -> str:
        """Human-readable ``"room:0->1 key_0:0->1"``."""
        if not diff:
            return "(no change)"
        return " ".join(f"{self._attrs[i].name}:{frm}->{to}" for i, frm, to in diff)

    # ------------------------------------------------------- TorchRL specs
    def abstract_spec(self, batch_shape=(), device=None):
        """Per-attribute bounded int64 TorchRL spec of shape ``[*batch_shape, N]``."""
        from torchrl.data import Bounded

        shape = torch.Size(batch_shape) + torch.Size([self.num_attributes])
        high = (self._sizes - 1).expand(shape).clone()
        return Bounded(low=torch.zeros(shape, dtype=torch.int64), high=high, shape=shape,
                       dtype=torch.int64, device=device)

    def predicates_spec(self, batch_shape=(), device=None):
        """Boolean TorchRL spec of shape ``[*batch_shape, M]``."""
        from torchrl.data import Binary

        shape = torch.Size(batch_shape) + torch.Size([self.num_predicates])
        return Binary(n=self.num_predicates, shape=shape, device=device, dtype=torch.bool)
