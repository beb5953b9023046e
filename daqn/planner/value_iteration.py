"""Vectorised, warm-started value iteration over the factored R-Max model.

Every Bellman sweep is a handful of numpy array operations over flattened
(state, applicable option, outcome) entries -- no Python loop over states:

    Q(s,o) = R(o) + gamma * sum_d T(o,d) (1 - E(o,d)) V(apply(s,d))     (known o)
    Q(s,o) = rmax / (1 - gamma)                                          (unknown o, R-Max)
    V(s)   = max(max_o Q(s,o), Q(s, explore))

``bincount`` sums entries per pair and ``maximum.reduceat`` takes the max per state over
pairs sorted by state. The sort order is cached until the model's structure changes.

Example:
    >>> vi = ValueIteration(gamma=0.99, rmax=1.0, m=100)
    >>> V, Q, iters = vi.solve(model, V0=None, optimistic=True)
"""
from __future__ import annotations

import numpy as np

from daqn.planner.model import UNDISCOVERED, FactoredModel
from daqn.planner.strategies import PlannerStrategies


class ValueIteration:
    """Solves the model's Bellman equation; caches index arrays between calls.

    Args:
        gamma: L1 discount.
        rmax: R-Max reward; unknown options and unretired explore options are worth
            ``rmax / (1 - gamma)``.
        m: tries after which an option counts as known.
        n_explore: executions after which a state's explore option retires (kept while the
            state has no other applicable option).
        tol: stop when the largest value change in a sweep is below this.
        max_iters: hard cap on sweeps per solve.
        m_weak: tries after which a *weak* option counts as known in R-Max planning (``None`` =
            ``m``, the paper). Why: with a learned L0 an option's first m tries are mostly random
            (epsilon 1 until an evaluation run succeeds), and an option that a random walk seldom
            completes is then valued as nearly impossible and never tried again while its head
            could still learn it; a weak option keeps its R-Max value up to ``m_weak`` tries.
        weak_success: an option is weak while its recent evaluation success rate is below this
            (or it has no evaluation run yet).
        strategies: the planner's strategies (:mod:`daqn.planner.strategies`): who shares an
            explore budget (bound to the abstraction), the outcome model and the options
            evaluation planning uses; ``None``: the paper's.
    """

    def __init__(self, gamma: float = 0.99, rmax: float = 1.0, m: int = 100, n_explore: int = 100,
                 tol: float = 1e-4, max_iters: int = 1000, m_weak: int | None = None,
                 weak_success: float = 0.5, strategies: PlannerStrategies | None = None):
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"ValueIteration: gamma must be in [0, 1), got {gamma}")
        if m < 1 or n_explore < 0 or tol <= 0 or max_iters < 1:
            raise ValueError(
                f"ValueIteration: need m >= 1, n_explore >= 0, tol > 0, max_iters >= 1 "
                f"(got m={m}, n_explore={n_explore}, tol={tol}, max_iters={max_iters})"
            )
        m_weak = m if m_weak is None else int(m_weak)
        if m_weak < m or not 0.0 <= weak_success <= 1.0:
            raise ValueError(f"ValueIteration: need m_weak >= m and weak_success in [0, 1] "
                             f"(got m_weak={m_weak}, m={m}, weak_success={weak_success})")
        self.m_weak, self.weak_success = m_weak, float(weak_success)
        self.strategies = PlannerStrategies() if strategies is None else strategies
        self.budgets, self.outcomes = self.strategies.budgets, self.strategies.outcomes
        self.eval_min_tries = self.strategies.evaluation.min_tries(m)
        self.gamma, self.rmax, self.m, self.n_explore = float(gamma), float(rmax), int(m), int(n_explore)
        self.tol, self.max_iters = float(tol), int(max_iters)
        self.vmax = self.rmax / (1.0 - self.gamma)
        self._version = None
        self._cache: dict = {}

    def reset(self) -> None:
        """Forget cached structure (a checkpoint replaced the model)."""
        self._version = None
        self.strategies.reset()

    def structure(self, model: FactoredModel) -> dict:
        """The model's index arrays (pairs, entries, their order by state), cached until its
        structure changes."""
        if self._version != model.structure_version:
            a = model.arrays()
            order = np.argsort(a["pair_state"], kind="stable")
            sorted_states = a["pair_state"][order]
            has, starts = np.unique(sorted_states, return_index=True)
            a.update(order=order, states_with_pairs=has, starts=starts,
                     n_pairs_per_state=np.bincount(a["pair_state"], minlength=model.num_states))
            a["entry_option"] = a["pair_option"][a["entry_pair"]] if len(a["entry_pair"]) else \
                np.zeros(0, np.int64)
            self._cache, self._version = a, model.structure_version
        return self._cache

    def explore_active(self, model: FactoredModel) -> np.ndarray:
        """bool [S]: the state's explore option is still available."""
        a = self.structure(model)
        return (self.budgets.spent(model) < self.n_explore) | (a["n_pairs_per_state"] == 0)

    def known_options(self, model: FactoredModel, tries: np.ndarray, optimistic: bool = True) -> np.ndarray:
        """bool [O]: the option's statistics are used (else it is worth R-Max, or excluded when
        not ``optimistic``). Evaluation planning uses every option with ``eval_min_tries`` tries."""
        if not optimistic:
            return tries >= self.eval_min_tries
        known = tries >= self.m
        if self.m_weak > self.m:
            known &= ~self.weak_options(model) | self.weak_tries_spent(tries)
        return known

    def weak_tries_spent(self, tries: np.ndarray) -> np.ndarray:
        """bool [O]: the option has had the tries a weak option gets (m_weak and any retries)."""
        return tries >= self.m_weak + self.strategies.weak.extra_tries(len(tries))

    def weak_options(self, model: FactoredModel) -> np.ndarray:
        """bool [O]: the option's evaluation runs succeed below ``weak_success``, or it has none."""
        return ~(model.eval_success_rates() >= self.weak_success)

    def optimism_sources(self, model: FactoredModel) -> np.ndarray:
        """bool [S]: what R-Max is drawn to: the state's explore run is still available, or an
        option there is not yet known or has paid a reward. States seen only at an episode's end
        are left out: nothing can be done there."""
        a = self.structure(model)
        st = model.statistics()
        return self._sources(model, a, st, self.known_options(model, st["tries"], True)[a["pair_option"]])

    def _sources(self, model: FactoredModel, a: dict, st: dict, known: np.ndarray) -> np.ndarray:
        """:meth:`optimism_sources` from the structure, statistics and per-pair known flags."""
        out = self.explore_active(model).copy()
        np.logical_or.at(out, a["pair_state"], ~known | (st["reward_sum"][a["pair_option"]] > 0))
        return out & model.alive.view()

    def reaches_optimism(self, model: FactoredModel, state: int) -> bool:
        """True when known options lead from ``state`` to an explore run, an unknown option or
        a rewarding option (R-Max planning). An exact search: after a warm-started solve the
        value of a state cut off from all of them is only small, not zero. Outcomes that always
        ended the episode lead nowhere (``solve`` gives them no weight either), nor outcomes that
        the outcome model gives no weight at the pair's state."""
        a = self.structure(model)
        st = model.statistics()
        known = self.known_options(model, st["tries"], True)[a["pair_option"]]
        source = self._sources(model, a, st, known)
        step = known[a["entry_pair"]] if len(a["entry_pair"]) else np.zeros(0, bool)
        if len(a["entry_pair"]):
            count = st["outcome_count"][a["entry_outcome"]]
            step &= (count > 0) & (st["outcome_terminal"][a["entry_outcome"]] < count)
            step &= self.outcomes.probs(a, st) > 0
        frm = a["pair_state"][a["entry_pair"][step]]
        to = np.where(a["entry_next"][step] == UNDISCOVERED, frm, a["entry_next"][step])
        reached = np.zeros(model.num_states, bool)
        reached[state] = True
        while True:
            if (reached & source).any():
                return True
            new = np.zeros_like(reached)
            new[to[reached[frm]]] = True
            new &= ~reached
            if not new.any():
                return False
            reached |= new

    def solve(self, model: FactoredModel, V0: np.ndarray | None = None, optimistic: bool = True):
        """Run value iteration; returns ``(V [S], Q [P] per pair, sweeps)``.

        Args:
            model: the factored model.
            V0: warm start (shorter than S is padded: new states start at the optimistic value
                in R-Max mode, 0 in evaluation mode).
            optimistic: R-Max planning (True) or evaluation planning over known options only
                (unknown options and explore excluded).

        An outcome of a known option whose target state has never been seen counts as no change
        (the option's outcomes are pooled over every state it applies to, so a prediction need
        not hold in a new key configuration); valuing such a target optimistically kept the
        planner retrying an impossible option forever. Unknown options and explore options
        carry the optimism instead.
        """
        S = model.num_states
        a = self.structure(model)
        P = len(a["pair_state"])
        st = model.statistics()
        fill = self.vmax if optimistic else 0.0
        V = np.full(S, fill)
        if V0 is not None and len(V0):
            k = min(len(V0), S)
            V[:k] = np.asarray(V0, np.float64)[:k]
        if S == 0:
            return V, np.zeros(0), 0
        tries = st["tries"]
        known_opt = self.known_options(model, tries, optimistic)
        known_pair = known_opt[a["pair_option"]] if P else np.zeros(0, bool)
        # per-entry weights gamma * T(o,d) * (1 - E(o,d)), restricted to known pairs
        if len(a["entry_pair"]):
            keep = known_pair[a["entry_pair"]]
            e_pair = a["entry_pair"][keep]
            e_next = a["entry_next"][keep]
            e_next = np.where(e_next == UNDISCOVERED, a["pair_state"][e_pair], e_next)
            e_out = a["entry_outcome"][keep]
            cnt = st["outcome_count"][e_out]
            term = np.divide(st["outcome_terminal"][e_out], cnt, out=np.zeros_like(cnt), where=cnt > 0)
            w = self.gamma * self.outcomes.probs(a, st)[keep] * (1.0 - term)
        else:
            e_pair = e_next = np.zeros(0, np.int64)
            w = np.zeros(0)
        r_opt = st["reward_sum"] / np.maximum(tries, 1.0)
        r_pair = r_opt[a["pair_option"]] if P else np.zeros(0)
        q_unknown = self.vmax if optimistic else -np.inf
        q_const = np.where(known_pair, r_pair, q_unknown)
        if optimistic:
            base = np.where(self.explore_active(model), self.vmax, -np.inf)
        else:
            base = np.full(S, -np.inf)
        order, has, starts = a["order"], a["states_with_pairs"], a["starts"]

        def q_of(V):
            s = np.bincount(e_pair, weights=w * V[e_next], minlength=P) if P else np.zeros(0)
            return np.where(known_pair, q_const + s, q_const)

        def v_of(Q):
            Vn = base.copy()
            if P:
                Vn[has] = np.maximum(Vn[has], np.maximum.reduceat(Q[order], starts))
            Vn[~np.isfinite(Vn)] = 0.0
            return Vn

        sweeps = 0
        for sweeps in range(1, self.max_iters + 1):
            Vn = v_of(q_of(V))
            delta = np.max(np.abs(Vn - V))
            V = Vn
            if delta < self.tol:
                break
        return V, q_of(V), sweeps
