"""Explore budgets shared by states that an explore run cannot tell apart (``explore_scope=local``).

The paper gives every abstract state its own explore option with N_explore runs. With objects
in the state (keys held, which keys and doors are gone) every new key-and-door configuration
repeats those runs in every sector it reaches, although a random run from (room 18, sector 1)
discovers the same moves whichever key was picked up three rooms away: on the original Toy MR
map the oracle planner's seed 2 spent its 71k explore runs on 742 states, 40 of them in one room,
and 93% of its frames walking back to them after the deaths those runs cause.

Here states share one budget when they agree on their location (the planner's joint
"location" attributes), their predicates and every attribute that can matter there. Which
attributes can be left out is learnt from the observed transitions: an attribute is an
*object* of the few locations where it changed (a key on the floor, a door, opened from
either side) when every observed change of it came with a change of an attribute that changed
at more locations (the keys held: picked up in one room, spent in others). An object is left out
of every other location's groups; everything else that ever changed is kept everywhere. So
until a key has been both picked up and spent somewhere else, holding it makes every state new
(the paper's behaviour), and after that a location reached with a new number of keys held, or
with a changed object of its own, still starts a new group.

Under ``option_diffs=counted`` (:mod:`daqn.planner.diffs`) a counter enters the groups as none
or some: an option then spends one key whatever the count, so an explore run holding two keys
finds no move that one holding one key cannot (no single move here spends two), and the paper's
re-exploration of every sector of the map once per key count goes.
"""
from __future__ import annotations

import numpy as np


def explore_groups(attrs: np.ndarray, preds: np.ndarray, transitions, location, counted=()) -> np.ndarray:
    """Group id per state (int64 [S]); states with the same id share one explore budget.

    Args:
        attrs: int [S, N] abstract states.
        preds: bool [S, M] their predicates.
        transitions: iterable of observed ``(from_state, to_state)`` index pairs.
        location: attribute indices that form the location (room, sector).
        counted: counter attributes (outside the location) whose changes are amounts: grouped
            as none or some.
    """
    attrs = np.asarray(attrs, np.int64)
    S, N = attrs.shape
    if S == 0:
        return np.zeros(0, np.int64)
    loc_cols = np.asarray(sorted(location), np.int64)
    other = np.setdiff1d(np.arange(N), loc_cols)
    _, loc_id = np.unique(attrs[:, loc_cols], axis=0, return_inverse=True)
    loc_id = loc_id.reshape(-1)
    relevant = np.zeros((S, len(other)), bool)
    pairs = np.asarray(list(transitions), np.int64).reshape(-1, 2)
    if len(pairs) and len(other):
        frm = pairs[:, 0]
        changed = attrs[frm][:, other] != attrs[pairs[:, 1]][:, other]  # [T, K]
        at = np.zeros((int(loc_id.max()) + 1, len(other)), bool)  # attribute k changed at location l
        rows, cols = np.nonzero(changed)
        at[loc_id[frm[rows]], cols] = True
        n_at = at.sum(0)  # locations where each attribute changed
        # an object only ever changes together with an attribute that changed at more locations
        most = np.where(changed, n_at[None], 0).max(1)  # [T]
        obj = (n_at > 0) & ~(changed & (most[:, None] <= n_at[None])).any(0)
        relevant = (n_at > 0)[None] & ~(obj[None] & ~at[loc_id])
    shown = attrs[:, other].copy()
    some = np.isin(other, np.asarray(counted, np.int64))
    shown[:, some] = np.minimum(shown[:, some], 1)
    masked = np.where(relevant, shown, np.iinfo(np.int64).min)
    key = np.concatenate([loc_id[:, None], np.asarray(preds, np.int64).reshape(S, -1), masked], axis=1)
    _, group = np.unique(key, axis=0, return_inverse=True)
    return group.reshape(-1).astype(np.int64)
