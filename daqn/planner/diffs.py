"""How an option's attribute difference applies to a state: the paper's values, or amounts.

The paper's option is a set of triples ``(attribute, from, to)``: it applies where each
attribute equals its ``from`` and sets it to ``to``. For a count that reads "open door 3
holding exactly one key": holding two, the same door is another option, found only by new
random runs at that door. On the original Toy MR map the last two rooms lie behind two doors
in a row, so the planner has to open door 3 holding two keys; with the paper's triples every
learned-L0 run stopped at 22 rooms or fewer within 2M frames, although "open door 3" was
known (holding one key) since 1.56M on seed 0 (docs/results.md, Toy MR).

:class:`CountedDiffs` reads a change of a counter attribute (``Attribute.counter``: keys held)
as an amount: ``(keys_held, 1, 0)`` is "spend one key" and applies holding one or more. A
counter's triple is kept in one canonical form, ``from`` the least value the change needs,
so "spend one holding two" (2 -> 1) is the same option as "spend one holding one" (1 -> 0)
and the two share one L0 head and one set of statistics; shared explore budgets then see a
counter as none or some (:mod:`daqn.planner.explore_scope`). :class:`AbsoluteDiffs` is the paper.

Example:
    >>> diffs = CountedDiffs().bind(counters=(1,))
    >>> diffs.canonical(((0, 5, 6), (1, 2, 1)))
    ((0, 5, 6), (1, 1, 0))
    >>> diffs.applies((5, 3), ((0, 5, 6), (1, 1, 0))), diffs.apply((5, 3), ((0, 5, 6), (1, 1, 0)))
    (True, (6, 2))
"""
from __future__ import annotations

import numpy as np

from daqn.abstraction.spec import Diff, apply_diff, diff_applies

__all__ = ["AbsoluteDiffs", "CountedDiffs"]


class AbsoluteDiffs:
    """The paper: ``(i, from, to)`` applies where attribute i equals ``from`` and sets ``to``."""

    name = "absolute"
    counters: tuple = ()

    def bind(self, counters=()) -> "AbsoluteDiffs":
        """This form for an abstraction whose counter attributes are ``counters`` (indices)."""
        return self

    def canonical(self, diff: Diff) -> Diff:
        """The one form of ``diff`` that options and outcomes are keyed by."""
        return diff

    def applies(self, state, diff: Diff) -> bool:
        return diff_applies(state, diff)

    def apply(self, state, diff: Diff) -> tuple:
        """The state after ``diff`` (check :meth:`applies` first)."""
        return apply_diff(state, diff)

    def fits(self, attrs: np.ndarray, frm: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """bool: rows of ``attrs`` that options ``(frm, mask)`` apply to (broadcast over rows,
        reduced over the last axis); ``mask`` marks the attributes a difference names."""
        return ((np.asarray(attrs) == frm) | ~mask).all(-1)


class CountedDiffs(AbsoluteDiffs):
    """Counter attributes change by amounts; every other attribute as in the paper."""

    name = "counted"

    def __init__(self, counters=()):
        self.counters = tuple(sorted(int(i) for i in counters))

    def bind(self, counters=()) -> "CountedDiffs":
        return CountedDiffs(counters)

    def canonical(self, diff: Diff) -> Diff:
        if not self.counters:
            return diff
        out = []
        for i, a, b in diff:
            if i in self.counters:
                change = b - a
                a = max(0, -change)  # the least count the change needs: 0 to gain, n to spend n
                b = a + change
            out.append((i, a, b))
        return tuple(out)

    def applies(self, state, diff: Diff) -> bool:
        return all((int(state[i]) >= a) if i in self.counters else (int(state[i]) == a) for i, a, _ in diff)

    def apply(self, state, diff: Diff) -> tuple:
        out = [int(v) for v in state]
        for i, a, b in diff:
            out[i] = out[i] + (b - a) if i in self.counters else b
        return tuple(out)

    def fits(self, attrs, frm, mask) -> np.ndarray:
        attrs, frm = np.broadcast_arrays(np.asarray(attrs), np.asarray(frm))
        ok = attrs == frm
        if self.counters:
            c = list(self.counters)
            ok[..., c] = attrs[..., c] >= frm[..., c]
        return (ok | ~mask).all(-1)
