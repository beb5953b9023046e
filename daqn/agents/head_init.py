"""Warm start of a new option's L0 head from its sibling's trained head.

Why: the paper's options are attribute differences, so "pick up key 1 holding no key"
(keys 0 -> 1, key 1 0 -> 1) and "pick up key 1 holding one key" (keys 1 -> 2, key 1 0 -> 1) are
two options with two heads. The second is found late, its head starts from scratch, and the
planner judges an option on its first m tries: one whose mostly random runs seldom reach the
goal is valued as nearly impossible and is not chosen again. On the original Toy MR map (seed 1,
2.45M frames, docs/results.md) both second-key pickups ended their 100 tries at 1% and 7%
success while their first-key siblings succeeded 87% and 93% of the time: the learned L0 could
not plan to hold two keys, which the solution needs. A sibling's head already walks to that key.

A sibling of option o is an earlier option whose difference changes the same attributes by the
same amounts, with the same triples on the joint "location" attributes (so "room 5, sector 0 ->
1" and "room 9, sector 0 -> 1" are not siblings) -- the same movement with another inventory, or
the same difference under other predicates. Among several, the one with the most identical
triples and then the most tries wins.

Example:
    >>> sibling_option(model, option=77, joint=((0, 1),))  # doctest: +SKIP
    39
"""
from __future__ import annotations

from daqn.planner.model import FactoredModel

__all__ = ["sibling_option"]


def sibling_option(model: FactoredModel, option: int, joint: tuple = ()) -> int | None:
    """The earlier option whose trained head ``option``'s head should start from, or None.

    ``joint``: groups of attribute indices that form one attribute of the paper (the planner's
    ``joint``); their triples must be identical. Options without a try are never chosen (their
    heads are as fresh as the new one), nor one that shares no triple at all.
    """
    diff = model.option_diff[option]
    located = {i for group in joint for i in group}
    indices = [i for i, _, _ in diff]
    tries = model.tries.view()
    best, best_key = None, None
    for other in range(option):
        theirs = model.option_diff[other]
        if [i for i, _, _ in theirs] != indices or tries[other] == 0:
            continue
        same = 0
        for (i, a, b), (_, c, d) in zip(diff, theirs):
            if b - a != d - c or (i in located and (a, b) != (c, d)):
                break
            same += (a, b) == (c, d)
        else:
            if not same:
                continue
            key = (same, int(tries[other]))
            if best_key is None or key > best_key:
                best, best_key = other, key
    return best
