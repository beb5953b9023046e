"""Factored (object-oriented) R-Max model of the L1 abstract MDP.

The paper's L1 actions are *attribute differences* plus the predicates of the start state:
one option learned in one room applies to every state with the same predicates whose
attributes match the difference's "from" values. This module owns that structure:

- discovered abstract states (int64 [N] attributes, bool [M] predicates),
- discovered options ``(diff, predicates)`` with global try counts and outcome statistics
  (realised differences, mean env reward, terminal counts),
- the incremental applicability table (state, option) and the flattened
  (pair, outcome) -> next-state arrays that value iteration consumes.

New states add rows, new options add columns, new outcomes add one entry per applicable
state; nothing is rebuilt from scratch, so replanning stays cheap at ~1,000 states.

Example:
    >>> m = FactoredModel(num_attributes=2, num_predicates=1)
    >>> s0 = m.add_state((0, 0), (False,))
    >>> s1 = m.add_state((1, 0), (False,))
    >>> o = m.add_option(diff_between((0, 0), (1, 0)), (False,))
    >>> m.record_outcome(o, diff_between((0, 0), (1, 0)), reward=0.0, terminal=False)
"""
from __future__ import annotations

from collections import deque

import numpy as np

from daqn.abstraction.spec import Diff, apply_diff, diff_applies, diff_between  # noqa: F401 (re-exported)
from daqn.planner.diffs import AbsoluteDiffs

UNDISCOVERED = -1  # next-state index of an outcome that leads to a state not yet seen


class GrowArray:
    """A 1-D numpy array with amortised O(1) append (counts that VI reads every replan)."""

    def __init__(self, dtype, values=()):
        values = np.asarray(list(values), dtype)
        self._data = np.zeros(max(16, 2 * len(values)), dtype)
        self._data[: len(values)] = values
        self._n = len(values)

    def append(self, value) -> None:
        if self._n == len(self._data):
            self._data = np.concatenate([self._data, np.zeros_like(self._data)])
        self._data[self._n] = value
        self._n += 1

    def view(self) -> np.ndarray:
        return self._data[: self._n]

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        return self.view()[i]

    def __setitem__(self, i, value) -> None:
        self.view()[i] = value

    def __iter__(self):
        return iter(self.view().tolist())

    def tolist(self) -> list:
        return self.view().tolist()


class FactoredModel:
    """States, options and outcome statistics of the factored R-Max model.

    Args:
        num_attributes: N, the length of an abstract state.
        num_predicates: M, the number of boolean predicates.
        success_window: number of recent evaluation runs kept per option for its success rate.
        diffs: how a difference applies to a state (:mod:`daqn.planner.diffs`; the paper's
            ``AbsoluteDiffs`` by default). Options and outcomes are keyed by its canonical form.
    """

    def __init__(self, num_attributes: int, num_predicates: int, success_window: int = 10,
                 diffs: AbsoluteDiffs | None = None):
        if num_attributes < 1 or num_predicates < 0:
            raise ValueError(
                f"FactoredModel: need num_attributes >= 1 and num_predicates >= 0, "
                f"got {num_attributes}, {num_predicates}"
            )
        self.num_attributes = int(num_attributes)
        self.num_predicates = int(num_predicates)
        self.success_window = int(success_window)
        self.diffs = AbsoluteDiffs() if diffs is None else diffs
        # states
        self.state_index: dict[tuple, int] = {}
        self.state_attrs: list[tuple] = []
        self.state_preds: list[tuple] = []
        self._attrs_np = np.zeros((0, num_attributes), np.int64)
        self._preds_np = np.zeros((0, num_predicates), bool)
        self.explore_count = GrowArray(np.int64)
        # reached other than at an episode's end (a decision point, or a run ended there alive):
        # only such states can still use an explore run or an untried option
        self.alive = GrowArray(bool)
        # options
        self.option_index: dict[tuple, int] = {}
        self.option_diff: list[Diff] = []
        self.option_preds: list[tuple] = []
        self._opt_from = np.zeros((0, num_attributes), np.int64)
        self._opt_mask = np.zeros((0, num_attributes), bool)
        self._opt_preds_np = np.zeros((0, num_predicates), bool)
        self.tries = GrowArray(np.int64)
        self.reward_sum = GrowArray(np.float64)
        self.successes: list[int] = []
        self.eval_results: list[deque] = []
        self.option_pairs: list[list[int]] = []  # pair indices per option
        # outcomes (global ids)
        self.outcome_option: list[int] = []
        self.outcome_diff: list[Diff] = []
        self.outcome_count = GrowArray(np.int64)
        self.outcome_terminal = GrowArray(np.int64)
        self.option_outcomes: list[dict] = []  # per option: diff -> outcome id
        # applicability pairs (state, option) and flattened (pair, outcome) entries
        self.pair_state: list[int] = []
        self.pair_option: list[int] = []
        self.state_pairs: list[list[int]] = []
        self.pair_eval_results: list[deque] = []  # recent evaluation runs started in the pair's state
        # runs of each pair's option started in the pair's state, and of each (pair, outcome):
        # where an option behaves differently from one state to another (a door locked in this key
        # configuration, a head that fails from this start), the pooled statistics cannot tell
        self.pair_tries = GrowArray(np.int64)
        self.entry_count = GrowArray(np.int64)
        self._entry_of: dict[tuple, int] = {}  # (pair, outcome) -> entry
        self.entry_pair: list[int] = []
        self.entry_outcome: list[int] = []
        self.entry_next: list[int] = []
        self._pending: dict[tuple, list[int]] = {}  # undiscovered state -> entry indices
        # observed transitions for graph export: (from, to) -> [count, option ids seen]
        self.transitions: dict[tuple, dict] = {}
        self.structure_version = 0  # bumped on every structural change
        self.stats_version = 0  # bumped on every count change
        self._goals: dict[int, tuple[list[int], list[int]]] = {}  # option_goals, per state
        self._goals_version = -1

    # ------------------------------------------------------------------ states
    @property
    def num_states(self) -> int:
        return len(self.state_attrs)

    @property
    def num_options(self) -> int:
        return len(self.option_diff)

    @property
    def attrs_array(self) -> np.ndarray:
        """int64 [S, N] attributes of the discovered states (do not modify)."""
        return self._attrs_np

    @property
    def preds_array(self) -> np.ndarray:
        """bool [S, M] predicates of the discovered states (do not modify)."""
        return self._preds_np

    def _check_state(self, attrs, preds, where: str) -> tuple[tuple, tuple]:
        a = np.asarray(attrs).reshape(-1)
        p = np.asarray(preds).reshape(-1)
        if a.shape[0] != self.num_attributes or p.shape[0] != self.num_predicates:
            raise ValueError(
                f"{where}: expected {self.num_attributes} attributes and {self.num_predicates} "
                f"predicates, got {a.shape[0]} and {p.shape[0]}"
            )
        return tuple(int(v) for v in a), tuple(bool(v) for v in p)

    def add_state(self, attrs, preds) -> int:
        """Index of the state, adding it (and its applicability row) on its first visit."""
        key, pkey = self._check_state(attrs, preds, "FactoredModel.add_state")
        idx = self.state_index.get(key)
        if idx is not None:
            return idx
        idx = len(self.state_attrs)
        self.state_index[key] = idx
        self.state_attrs.append(key)
        self.state_preds.append(pkey)
        self._attrs_np = np.vstack([self._attrs_np, np.asarray(key, np.int64)[None]])
        self._preds_np = np.vstack([self._preds_np, np.asarray(pkey, bool).reshape(1, -1)])
        self.explore_count.append(0)
        self.alive.append(False)
        self.state_pairs.append([])
        for e in self._pending.pop(key, ()):  # outcomes that led here are now resolved
            self.entry_next[e] = idx
        if self.num_options:
            match = (self._opt_preds_np == self._preds_np[idx]).all(1)
            match &= self.diffs.fits(self._attrs_np[idx], self._opt_from, self._opt_mask)
            for o in np.flatnonzero(match):
                self._add_pair(idx, int(o))
        self.structure_version += 1
        return idx

    # ----------------------------------------------------------------- options
    def find_option(self, diff: Diff, preds) -> int | None:
        return self.option_index.get((self.diffs.canonical(tuple(diff)), tuple(bool(v) for v in preds)))

    def add_option(self, diff: Diff, preds) -> int:
        """Index of option ``(diff, preds)``, adding it (and its applicability column)."""
        diff = self.diffs.canonical(tuple(tuple(int(x) for x in t) for t in diff))
        if not diff:
            raise ValueError("FactoredModel.add_option: an option needs a non-empty difference")
        for i, _, _ in diff:
            if not 0 <= i < self.num_attributes:
                raise ValueError(f"FactoredModel.add_option: attribute index {i} out of range")
        pkey = tuple(bool(v) for v in np.asarray(preds).reshape(-1))
        if len(pkey) != self.num_predicates:
            raise ValueError(
                f"FactoredModel.add_option: expected {self.num_predicates} predicates, got {len(pkey)}"
            )
        key = (diff, pkey)
        if key in self.option_index:
            return self.option_index[key]
        o = len(self.option_diff)
        self.option_index[key] = o
        self.option_diff.append(diff)
        self.option_preds.append(pkey)
        frm = np.zeros(self.num_attributes, np.int64)
        mask = np.zeros(self.num_attributes, bool)
        for i, a, _ in diff:
            frm[i], mask[i] = a, True
        self._opt_from = np.vstack([self._opt_from, frm[None]])
        self._opt_mask = np.vstack([self._opt_mask, mask[None]])
        self._opt_preds_np = np.vstack([self._opt_preds_np, np.asarray(pkey, bool).reshape(1, -1)])
        self.tries.append(0)
        self.reward_sum.append(0.0)
        self.successes.append(0)
        self.eval_results.append(deque(maxlen=self.success_window))
        self.option_pairs.append([])
        self.option_outcomes.append({})
        if self.num_states:
            match = (self._preds_np == np.asarray(pkey, bool)).all(1)
            match &= self.diffs.fits(self._attrs_np, frm, mask)
            for s in np.flatnonzero(match):
                self._add_pair(int(s), o)
        self.structure_version += 1
        return o

    def applicable_options(self, state_idx: int) -> list[int]:
        return [self.pair_option[p] for p in self.state_pairs[state_idx]]

    def pair_of(self, state_idx: int, option: int) -> int:
        """Index of the (state, option) pair; ``KeyError`` where the option does not apply."""
        for p in self.state_pairs[state_idx]:
            if self.pair_option[p] == option:
                return p
        raise KeyError(f"FactoredModel.pair_of: option {option} does not apply at state {state_idx}")

    def goal_of(self, state_idx: int, option: int) -> tuple:
        return self.diffs.apply(self.state_attrs[state_idx], self.option_diff[option])

    def option_goals(self, state_idx: int) -> tuple[list[int], list[int]]:
        """The options that apply at a state, in increasing order, and the index of each one's
        goal state (-1 while that state has not been seen). Kept until the structure changes:
        the relabeler asks it for every row it rewrites."""
        if self._goals_version != self.structure_version:
            self._goals, self._goals_version = {}, self.structure_version
        goals = self._goals.get(state_idx)
        if goals is None:
            options = sorted(self.applicable_options(state_idx))
            find = self.state_index.get
            goals = self._goals[state_idx] = (options, [find(self.goal_of(state_idx, o), -1) for o in options])
        return goals

    # ---------------------------------------------------------------- outcomes
    def _next_index(self, state_idx: int, diff: Diff, entry: int) -> int:
        attrs = self.state_attrs[state_idx]
        if not self.diffs.applies(attrs, diff):
            return state_idx  # an outcome that does not apply here counts as no change
        target = self.diffs.apply(attrs, diff)
        idx = self.state_index.get(target)
        if idx is None:
            self._pending.setdefault(target, []).append(entry)
            return UNDISCOVERED
        return idx

    def _add_entry(self, pair: int, outcome: int) -> None:
        e = len(self.entry_pair)
        self._entry_of[(pair, outcome)] = e
        self.entry_count.append(0)
        self.entry_pair.append(pair)
        self.entry_outcome.append(outcome)
        self.entry_next.append(self._next_index(self.pair_state[pair], self.outcome_diff[outcome], e))

    def _add_pair(self, state_idx: int, option: int) -> None:
        p = len(self.pair_state)
        self.pair_state.append(state_idx)
        self.pair_option.append(option)
        self.state_pairs[state_idx].append(p)
        self.option_pairs[option].append(p)
        self.pair_eval_results.append(deque(maxlen=self.success_window))
        self.pair_tries.append(0)
        for out in self.option_outcomes[option].values():
            self._add_entry(p, out)

    def _ensure_outcome(self, option: int, diff: Diff) -> int:
        outs = self.option_outcomes[option]
        out = outs.get(diff)
        if out is None:
            out = len(self.outcome_option)
            outs[diff] = out
            self.outcome_option.append(option)
            self.outcome_diff.append(diff)
            self.outcome_count.append(0)
            self.outcome_terminal.append(0)
            for p in self.option_pairs[option]:
                self._add_entry(p, out)
            self.structure_version += 1
        return out

    def record_outcome(self, option: int, diff: Diff, reward: float, terminal: bool,
                       evaluation: bool = False, start: int | None = None) -> bool:
        """Count one finished run of ``option`` that realised ``diff``; returns success.
        ``start``: the state index the run began in (counted for that (state, option) pair too,
        and an evaluation run in the pair's window)."""
        if not 0 <= option < self.num_options:
            raise IndexError(f"FactoredModel.record_outcome: no option {option} ({self.num_options} known)")
        diff = self.diffs.canonical(tuple(tuple(int(x) for x in t) for t in diff))
        out = self._ensure_outcome(option, diff)
        self.outcome_count[out] += 1
        self.outcome_terminal[out] += int(bool(terminal))
        self.tries[option] += 1
        self.reward_sum[option] += float(reward)
        success = diff == self.option_diff[option]
        self.successes[option] += int(success)
        if start is not None:
            pair = self.pair_of(start, option)
            self.pair_tries[pair] += 1
            self.entry_count[self._entry_of[(pair, out)]] += 1
            if evaluation:
                self.pair_eval_results[pair].append(bool(success))
        if evaluation:
            self.eval_results[option].append(bool(success))
        self.stats_version += 1
        return success

    def record_transition(self, start_idx: int, end_idx: int, option: int) -> None:
        """Remember an observed abstract transition (option -1 = explore) for graph export."""
        if start_idx == end_idx:
            return
        t = self.transitions.setdefault((start_idx, end_idx), {"count": 0, "options": set()})
        t["count"] += 1
        t["options"].add(int(option))

    def success_rate(self, option: int) -> float | None:
        """Success rate over the recent evaluation runs, None before any."""
        res = self.eval_results[option]
        return (sum(res) / len(res)) if res else None

    def pair_success_rate(self, pair: int, min_runs: int = 1) -> float | None:
        """Success rate over the recent evaluation runs of a (state, option) pair (index, see
        :meth:`pair_of`); None while fewer than ``min_runs`` are kept."""
        res = self.pair_eval_results[pair]
        return (sum(res) / len(res)) if len(res) >= max(1, min_runs) else None

    def eval_success_rates(self) -> np.ndarray:
        """float [O]: :meth:`success_rate` of every option, NaN before its first evaluation run."""
        return np.fromiter(((sum(r) / len(r)) if r else np.nan for r in self.eval_results),
                           np.float64, self.num_options)

    # ------------------------------------------------------------------ arrays
    def arrays(self) -> dict:
        """Flattened numpy views for value iteration (rebuild only on structure change)."""
        return {
            "pair_state": np.asarray(self.pair_state, np.int64),
            "pair_option": np.asarray(self.pair_option, np.int64),
            "entry_pair": np.asarray(self.entry_pair, np.int64),
            "entry_outcome": np.asarray(self.entry_outcome, np.int64),
            "entry_next": np.asarray(self.entry_next, np.int64),
        }

    def statistics(self) -> dict:
        """Per-option and per-outcome count arrays (views; read after every update)."""
        return {
            "tries": self.tries.view().astype(np.float64),
            "reward_sum": self.reward_sum.view(),
            "outcome_count": self.outcome_count.view().astype(np.float64),
            "outcome_terminal": self.outcome_terminal.view().astype(np.float64),
            "explore_count": self.explore_count.view(),
            "pair_tries": self.pair_tries.view().astype(np.float64),
            "entry_count": self.entry_count.view().astype(np.float64),
        }

    # ------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict:
        """Plain python (picklable) snapshot; :meth:`load_state_dict` replays it."""
        return {
            "num_attributes": self.num_attributes,
            "num_predicates": self.num_predicates,
            "success_window": self.success_window,
            "states": list(zip(self.state_attrs, self.state_preds)),
            "explore_count": self.explore_count.tolist(),
            "alive": self.alive.tolist(),
            "options": list(zip(self.option_diff, self.option_preds)),
            "tries": self.tries.tolist(),
            "reward_sum": self.reward_sum.tolist(),
            "successes": list(self.successes),
            "eval_results": [list(d) for d in self.eval_results],
            "outcomes": [
                (o, d, c, t) for o, d, c, t in zip(
                    self.outcome_option, self.outcome_diff, self.outcome_count, self.outcome_terminal)
            ],
            "transitions": {k: {"count": v["count"], "options": sorted(v["options"])}
                            for k, v in self.transitions.items()},
            # keyed by (state, option): replaying states then options orders pairs differently
            "pair_eval_results": {(s, o): list(r) for s, o, r in
                                  zip(self.pair_state, self.pair_option, self.pair_eval_results) if r},
            "pair_outcomes": {(self.pair_state[p], self.outcome_option[out], self.outcome_diff[out]): c
                              for (p, out), e in self._entry_of.items() if (c := int(self.entry_count[e]))},
        }

    @classmethod
    def from_state_dict(cls, sd: dict, diffs: AbsoluteDiffs | None = None) -> "FactoredModel":
        """The model of :meth:`state_dict`; ``diffs`` as the planner that wrote it had."""
        m = cls(sd["num_attributes"], sd["num_predicates"], sd["success_window"], diffs)
        for attrs, preds in sd["states"]:
            m.add_state(attrs, preds)
        m.explore_count = GrowArray(np.int64, sd["explore_count"])
        # checkpoints from before the flag: every state counts as reached alive (as it did then)
        m.alive = GrowArray(bool, sd.get("alive", [True] * len(sd["states"])))
        for diff, preds in sd["options"]:
            m.add_option(diff, preds)
        m.tries = GrowArray(np.int64, sd["tries"])
        m.reward_sum = GrowArray(np.float64, sd["reward_sum"])
        m.successes = list(sd["successes"])
        m.eval_results = [deque(r, maxlen=m.success_window) for r in sd["eval_results"]]
        for option, diff, count, term in sd["outcomes"]:
            out = m._ensure_outcome(option, tuple(tuple(t) for t in diff))
            m.outcome_count[out] = count
            m.outcome_terminal[out] = term
        m.transitions = {tuple(k): {"count": v["count"], "options": set(v["options"])}
                         for k, v in sd["transitions"].items()}
        # older checkpoints: no per-pair windows, or per-pair run counts ("pair_tries", retired) not read
        for (state, option), res in sd.get("pair_eval_results", {}).items():
            m.pair_eval_results[m.pair_of(state, option)].extend(res)
        # older checkpoints have no per-state outcome counts: their pairs start from none
        for (state, option, diff), count in sd.get("pair_outcomes", {}).items():
            pair = m.pair_of(state, option)
            m.pair_tries[pair] += count
            m.entry_count[m._entry_of[(pair, m.option_outcomes[option][tuple(tuple(t) for t in diff)])]] += count
        return m
