"""The planner's research variants as strategy objects; a preset picks each one by name.

The paper answers six questions one way; on Toy MR the project's recipe (``agent=daqn``)
answers them another (docs/results.md, "The planner of `agent=daqn`, measured with perfect
skills"). Each answer is one class here, so the planner and value iteration call a strategy
instead of testing a switch:

=================  ===========================  ====================================================
config key         paper (``agent=daqn_paper``)  other
=================  ===========================  ====================================================
``explore_scope``  ``state``: a budget a state   ``local``: states an explore run cannot tell apart
                                                 share one (:mod:`daqn.planner.explore_scope`)
``outcomes``       ``pooled`` over the states    ``per_state``: shrunk towards each state's own runs
``unseen_states``  ``stay``: worth no move       ``predicted``: the state joins the model
``eval_options``   ``known`` (m tries)           ``tried``: every option tried, as the original code
``weak_options``   ``write_off`` after m_weak    ``retry``: more tries after a rest
``option_diffs``   ``absolute``: values          ``counted``: a counter (keys held) changes by an
                                                 amount (:mod:`daqn.planner.diffs`)
=================  ===========================  ====================================================

:meth:`PlannerStrategies.named` builds them from those names (``agent.planner.<key>``), and
:meth:`PlannerStrategies.names` gives the names back for a checkpoint's config.

Example:
    >>> strategies = PlannerStrategies.named(outcomes="per_state", eval_options="tried")
    >>> strategies.names()["outcomes"], strategies.evaluation.min_tries(m=100)
    ('per_state', 1)
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from daqn.errors import choose
from daqn.planner.diffs import AbsoluteDiffs, CountedDiffs
from daqn.planner.explore_scope import explore_groups
from daqn.planner.model import UNDISCOVERED

STRANDED_VALUE = 0.01  # a state whose best option is worth less than this share of R-Max may be stranded


# ------------------------------------------------------------------ explore budgets
class ExploreBudgets:
    """The paper: every state has its own N_explore explore runs."""

    name = "state"
    shared = False

    def bind(self, num_attributes: int, joint: tuple) -> "ExploreBudgets":
        """This strategy for an abstraction's attributes and joint groups (room and sector)."""
        return self

    def spent(self, model) -> np.ndarray:
        """float [S]: explore runs drawn from the budget each state uses."""
        return model.explore_count.view()

    def groups(self, model) -> np.ndarray:
        """int64 [S]: the budget each state draws on."""
        return np.arange(model.num_states, dtype=np.int64)

    def renew_spent(self, planner) -> None:
        """Called before each R-Max solve; per-state budgets are never renewed."""

    def stranded(self, planner, state: int, best_q: float) -> bool:
        """Whether ``state`` should explore although its budget is spent (never, per state)."""
        return False

    def reset(self) -> None:
        """Forget caches (a checkpoint was loaded)."""


class SharedExploreBudgets(ExploreBudgets):
    """States an explore run cannot tell apart share one budget of N_explore runs.

    Why: a random run from a sector discovers the same moves whichever key was picked up rooms
    away, and per-state budgets repeat those runs in every key configuration. Two consequences
    are handled here. A state can be *stranded*: no explore run, unknown option or reward is
    reachable from it in this episode (what is left to try starts where only a new episode
    goes); there it explores instead of walking known, safe moves until the step limit. And
    once nothing is left to try anywhere, every budget grows by N_explore.

    Args:
        location: attribute indices of the location (the planner's joint group); ``bind`` sets it.
    """

    name = "local"
    shared = True

    def __init__(self, location: tuple | None = None):
        if location is not None and not len(location):
            raise ValueError("SharedExploreBudgets: location needs at least one attribute index")
        self.location = None if location is None else tuple(int(i) for i in location)
        self._key, self._groups = None, np.zeros(0, np.int64)

    def bind(self, num_attributes: int, joint: tuple) -> "SharedExploreBudgets":
        # an abstraction without a joint group (a user's quadrants) has no objects to leave out:
        # every state is its own location
        return SharedExploreBudgets(joint[0] if joint and joint[0] else tuple(range(num_attributes)))

    def spent(self, model) -> np.ndarray:
        counts, groups = model.explore_count.view(), self.groups(model)
        return np.bincount(groups, weights=counts)[groups] if len(groups) else counts

    def groups(self, model) -> np.ndarray:
        if self.location is None:
            raise RuntimeError("SharedExploreBudgets.groups: no location; bind the strategy to an abstraction first")
        key = (id(model), model.num_states, len(model.transitions))
        if key != self._key:
            self._groups = explore_groups(model.attrs_array, model.preds_array, model.transitions.keys(),
                                          self.location, model.diffs.counters)
            self._key = key
        return self._groups

    def renew_spent(self, planner) -> None:
        """Once no explore run, unknown option or reward is left at any state reached alive, every
        budget grows by N_explore (shared budgets give a hard-to-leave location N_explore random
        runs in all, where per-state budgets gave it one N_explore per key configuration; a
        known reward is exploited, not explored past). Explore runs a stranded state took beyond
        its budget count against its later rounds: they were random runs from there too."""
        m, vi = planner.model, planner.vi
        # with no state reached alive yet no new budget could ever be drawn on (nor end the loop)
        if not m.alive.view().any() or vi.n_explore == 0:
            return
        while not vi.optimism_sources(m).any():
            planner.new_explore_round()

    def stranded(self, planner, state: int, best_q: float) -> bool:
        """The best option is worth next to nothing and no explore run, unknown option or reward
        is reachable from ``state`` over known options. At an episode's start it means every
        source left is out of reach for good (a rarely reached key configuration's last explore
        run), so the planner grows the budgets."""
        return best_q < STRANDED_VALUE * planner.vi.vmax and not planner.vi.reaches_optimism(planner.model, state)

    def reset(self) -> None:
        self._key = None


# ------------------------------------------------------------------ outcome models
class PooledOutcomes:
    """The paper: an option's outcome distribution is one for every state it applies to."""

    name = "pooled"

    def probs(self, structure: dict, stats: dict) -> np.ndarray:
        """float [E]: the probability of each (pair, outcome) entry of the model's structure."""
        return stats["outcome_count"][structure["entry_outcome"]] / np.maximum(
            stats["tries"][structure["entry_option"]], 1.0)


class PerStateOutcomes(PooledOutcomes):
    """At each state, the pooled distribution shrunk towards the runs started there:
    ``(n_here(d) + C p_pooled(d)) / (n_here + C)``; an outcome below ``min_reach`` there leads
    nowhere. Why: an option that works in most key configurations can fail in every run from
    one (its door is locked there, a learned head fails from that start), and pooled, its 10%
    success kept the planner walking a two-room loop to retry it until the episode's step limit.

    Args:
        prior_weight: C, the pooled distribution's weight in runs.
        min_reach: the prior alone keeps a little weight on an outcome that never happened here,
            and a loop between two states multiplies it by 1 / (1 - gamma^2): below this it is gone.
    """

    name = "per_state"

    def __init__(self, prior_weight: float = 5.0, min_reach: float = 0.05):
        if not prior_weight > 0 or not 0.0 <= min_reach < 1.0:
            raise ValueError(f"PerStateOutcomes: need prior_weight > 0 and min_reach in [0, 1), "
                             f"got {prior_weight}, {min_reach}")
        self.prior_weight, self.min_reach = float(prior_weight), float(min_reach)

    def probs(self, structure: dict, stats: dict) -> np.ndarray:
        c = self.prior_weight
        p = (stats["entry_count"] + c * super().probs(structure, stats)) / (
            stats["pair_tries"][structure["entry_pair"]] + c)
        return np.where(p >= self.min_reach, p, 0.0)


# ------------------------------------------------------------------ never-seen states
class StayUnseen:
    """The paper's planner: a known option's outcome into a state never seen counts as no move."""

    name = "stay"

    def expand(self, planner) -> None:
        """Called before each R-Max solve: add states to the model (none here)."""

    def reset(self) -> None:
        """Forget caches (a checkpoint was loaded)."""


class PredictedStates(StayUnseen):
    """A never-seen state that a known option's live outcome (one that does not always end the
    episode) leads to from a state reached, or itself predicted, joins the model, with its
    predicates from the abstraction. Why: the planner then plans through key configurations it
    has not walked yet, where the paper's planner finds them only by random runs.

    Args:
        predicates: the abstraction's predicates of an abstract state (``Projection.predicates``);
            without it (a planner rebuilt for a report) no state is predicted.
    """

    name = "predicted"

    def __init__(self, predicates=None):
        self.predicates = predicates
        self._key = None

    def expand(self, planner) -> None:
        """Add every predicted state until none is left (a closure: each new state brings its own
        applicable options); runs when the model's structure or its known options changed."""
        m, vi = planner.model, planner.vi
        if self.predicates is None:
            return
        while True:
            known = vi.known_options(m, m.tries.view().astype(np.float64), True)
            key = (m.structure_version, int(known.sum()))
            if key == self._key:
                return
            self._key = key
            a = vi.structure(m)
            e_pair, e_out = a["entry_pair"], a["entry_outcome"]
            count, term = m.outcome_count.view()[e_out], m.outcome_terminal.view()[e_out]
            live = ((a["entry_next"] == UNDISCOVERED) & known[a["entry_option"]] & (count > term)
                    & m.alive.view()[a["pair_state"][e_pair]]) if len(e_pair) else np.zeros(0, bool)
            new = {m.diffs.apply(m.state_attrs[m.pair_state[e_pair[e]]], m.outcome_diff[e_out[e]])
                   for e in np.flatnonzero(live)}
            for target in new:
                planner.observe_state(target, self.predicates(np.asarray(target, np.int64)))
            planner.predicted_states += len(new)

    def reset(self) -> None:
        self._key = None


# ------------------------------------------------------------------ evaluation options
class KnownOptions:
    """The paper: evaluation runs plan over known options only (m tries)."""

    name = "known"

    def min_tries(self, m: int) -> int:
        """Tries after which evaluation planning uses an option."""
        return int(m)


class TriedOptions(KnownOptions):
    """Evaluation runs plan over every option tried, with its empirical outcomes, as the original
    implementation's evaluation value iteration does. Why: an option on the way to a reward
    found late is used at once instead of after its m tries, which take as many walks along the
    whole route (the goal's option ends the episode)."""

    name = "tried"

    def min_tries(self, m: int) -> int:
        return 1


# ------------------------------------------------------------------ weak options
class WriteOffWeak:
    """An option tried ``m_weak`` times counts as known with what its runs showed, for good (with
    the paper's ``m_weak = m``, every option after its m tries)."""

    name = "write_off"

    def extra_tries(self, num_options: int) -> np.ndarray:
        """int64 [O]: tries each weak option gets beyond ``m_weak`` (none here)."""
        return np.zeros(num_options, np.int64)

    def tried(self, option: int, runs: int) -> None:
        """The planner ran ``option``; ``runs`` counts its option runs so far."""

    def renew(self, planner) -> None:
        """Called before each R-Max solve."""

    def copy(self) -> "WriteOffWeak":
        """A fresh strategy of the same settings, for another planner."""
        return type(self)()

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict, runs: int) -> None:
        """``runs``: the planner's option runs at the checkpoint."""


class RetryWeak(WriteOffWeak):
    """A weak option whose tries are spent gets ``tries`` more once the planner has made ``rest``
    option runs without trying it, the rest doubling after each retry.

    Why: written off, an option is never tried again, so its head never sees another run and its
    zero stays zero. On the original Toy MR map seeds 1 and 2 stopped at 22 and 18 rooms that way:
    the key in room 14's dead-end corridor (14 of 300 runs, all random walks; 0 of its last 10 evaluation runs)
    and a two-cell sector between traps in room 18 (12 of 300); at 2.0M frames the replay held no
    run of the first option at all. Continued from there with retries, seed 1's key option won 6
    of its last 10 evaluation runs within 58 tries and the seed found all 24 rooms at 2.315M
    (docs/notes/2026-12-22-journal.md). A truly impossible option costs ``tries`` runs per rest,
    a share that halves with each retry.

    Args:
        rest: option runs (of any option) between the last try and the first retry.
        tries: tries each retry grants.
    """

    name = "retry"

    def __init__(self, rest: int = 20_000, tries: int = 100):
        if rest < 1 or tries < 1:
            raise ValueError(f"RetryWeak: need rest >= 1 and tries >= 1, got {rest}, {tries}")
        self.rest, self.tries = int(rest), int(tries)
        self.extra = np.zeros(0, np.int64)     # tries granted beyond m_weak, per option
        self.retries = np.zeros(0, np.int64)   # retries granted, per option (the rest doubles each)
        self.last_try = np.zeros(0, np.int64)  # the planner's option runs at each option's last run
        self.runs = 0

    def _grow(self, num_options: int) -> None:
        if num_options > len(self.extra):
            new = num_options - len(self.extra)
            self.extra = np.concatenate([self.extra, np.zeros(new, np.int64)])
            self.retries = np.concatenate([self.retries, np.zeros(new, np.int64)])
            self.last_try = np.concatenate([self.last_try, np.full(new, self.runs, np.int64)])

    def extra_tries(self, num_options: int) -> np.ndarray:
        self._grow(num_options)
        return self.extra[:num_options]

    def tried(self, option: int, runs: int) -> None:
        self._grow(option + 1)  # options new since the last run rest from then
        self.runs = int(runs)
        self.last_try[option] = self.runs

    def renew(self, planner) -> None:
        vi, model = planner.vi, planner.model
        if vi.m_weak <= vi.m or model.num_options == 0:
            return
        tries = model.tries.view()[: model.num_options].astype(np.int64)
        spent = vi.weak_tries_spent(tries)
        rested = planner.option_runs - self.last_try >= self.rest * 2 ** self.retries
        retry = vi.weak_options(model) & spent & rested
        if retry.any():
            self.extra[retry] = tries[retry] - vi.m_weak + self.tries  # `tries` more from now
            self.retries[retry] += 1
            self.last_try[retry] = planner.option_runs  # the next rest starts when these tries end

    def copy(self) -> "RetryWeak":
        return type(self)(self.rest, self.tries)

    def state_dict(self) -> dict:
        return {"extra": self.extra.copy(), "retries": self.retries.copy(), "last_try": self.last_try.copy()}

    def load_state_dict(self, state: dict, runs: int) -> None:
        # a checkpoint of a planner without retries: every option's first rest starts now
        self.runs = int(runs)
        self.extra, self.retries, self.last_try = (np.asarray(state.get(k, np.zeros(0)), np.int64).copy()
                                                    for k in ("extra", "retries", "last_try"))


# ------------------------------------------------------------------ the set a preset picks
#: config key -> {name: strategy class}
STRATEGIES = {
    "explore_scope": {c.name: c for c in (ExploreBudgets, SharedExploreBudgets)},
    "outcomes": {c.name: c for c in (PooledOutcomes, PerStateOutcomes)},
    "unseen_states": {c.name: c for c in (StayUnseen, PredictedStates)},
    "eval_options": {c.name: c for c in (KnownOptions, TriedOptions)},
    "weak_options": {c.name: c for c in (WriteOffWeak, RetryWeak)},
    "option_diffs": {c.name: c for c in (AbsoluteDiffs, CountedDiffs)},
}


def _strategy_class(key: str, name: str):
    return choose(STRATEGIES[key], f"RMaxPlanner: {key}", name)


@dataclass
class PlannerStrategies:
    """The six strategies of one planner (the defaults are the paper's)."""

    budgets: ExploreBudgets = field(default_factory=ExploreBudgets)
    outcomes: PooledOutcomes = field(default_factory=PooledOutcomes)
    unseen: StayUnseen = field(default_factory=StayUnseen)
    evaluation: KnownOptions = field(default_factory=KnownOptions)
    weak: WriteOffWeak = field(default_factory=WriteOffWeak)
    diffs: AbsoluteDiffs = field(default_factory=AbsoluteDiffs)

    @classmethod
    def named(cls, explore_scope: str = "state", outcomes: str = "pooled", unseen_states: str = "stay",
              eval_options: str = "known", weak_options: str = "write_off", option_diffs: str = "absolute",
              predicates=None) -> "PlannerStrategies":
        """The strategies of the config names; ``predicates`` for ``unseen_states=predicted``."""
        unseen = _strategy_class("unseen_states", unseen_states)
        return cls(budgets=_strategy_class("explore_scope", explore_scope)(),
                   outcomes=_strategy_class("outcomes", outcomes)(),
                   unseen=unseen(predicates) if unseen is PredictedStates else unseen(),
                   evaluation=_strategy_class("eval_options", eval_options)(),
                   weak=_strategy_class("weak_options", weak_options)(),
                   diffs=_strategy_class("option_diffs", option_diffs)())

    def names(self) -> dict:
        """The config names of these strategies (a checkpoint's planner config)."""
        return {"explore_scope": self.budgets.name, "outcomes": self.outcomes.name,
                "unseen_states": self.unseen.name, "eval_options": self.evaluation.name,
                "weak_options": self.weak.name, "option_diffs": self.diffs.name}

    def bind(self, num_attributes: int, joint: tuple, counters: tuple = ()) -> "PlannerStrategies":
        """These strategies for one planner of an abstraction (the shared budgets' location, the
        counter attributes; strategies with caches are copied, so two planners never share one)."""
        unseen = copy.copy(self.unseen)
        unseen.reset()
        return replace(self, budgets=self.budgets.bind(num_attributes, joint), unseen=unseen, weak=self.weak.copy(),
                       diffs=self.diffs.bind(counters))

    def reset(self) -> None:
        """Forget every strategy's caches (a checkpoint was loaded)."""
        self.budgets.reset()
        self.unseen.reset()
