"""RMaxPlanner: the L1 agent of DAQN (object-oriented R-Max over attribute differences).

It owns the factored model, replans after every finished option (warm-started value
iteration), picks the next option greedily (random tie-breaking) and tells L0 which head
and epsilon to use:

- explore options share L0 head 0 and act with epsilon 1;
- discovered option k uses head k + 1 and epsilon ``max(min_epsilon, 1 - success rate)``
  over its recent evaluation runs, wherever they started (1.0 before any);
- a share ``eval_fraction`` of option runs are evaluation runs at ``min_epsilon``.

Example:
    >>> planner = RMaxPlanner(num_attributes=2, num_predicates=1, m=10, n_explore=10)
    >>> choice = planner.choose([0, 0], [False])
    >>> planner.record(choice, reward=0.0, end_abstract=[1, 0], end_predicates=[False],
    ...                terminal=False)
"""
from __future__ import annotations

import inspect
import time
from dataclasses import dataclass

import numpy as np

from daqn.errors import ConfigError
from daqn.planner.model import UNDISCOVERED, FactoredModel, apply_diff, diff_between
from daqn.planner.value_iteration import ValueIteration

EXPLORE = -1  # option id of a state's explore option
EXPLORE_HEAD = 0  # the L0 head every explore option shares


def head_of(option: int) -> int:
    """The L0 head of a planner option: explore options share head 0, option k has head k + 1."""
    return EXPLORE_HEAD if option == EXPLORE else option + 1


def heads_needed(num_options: int) -> int:
    """L0 heads that ``num_options`` discovered options and the explore head take."""
    return num_options + 1


EXPLORE_SCOPES = ("state", "local")  # who shares an explore budget (see daqn.planner.explore_scope)
UNSEEN_STATES = ("stay", "predicted")  # what a known option's outcome into a never-seen state is worth
OUTCOME_MODELS = {"pooled": None, "per_state": 5.0}  # name -> the pooled prior's weight in runs (ValueIteration)
EVAL_OPTIONS = ("known", "tried")  # which options evaluation planning uses (ValueIteration's eval_min_tries)
PAIR_MIN_EVAL_RUNS = 3  # evaluation runs a (start state, option) pair needs for its rate in the report


class HeadCapacityError(RuntimeError):
    """L1 discovered more options than the L0 network has heads (``agent.network.head_capacity``)."""


@dataclass
class OptionChoice:
    """One option run chosen by the planner (what L0 needs, and what ``record`` needs back)."""

    option: int  # discovered option id, or EXPLORE
    head: int  # L0 head index (0 = shared explore head)
    start_index: int
    start: np.ndarray  # int64 [N]
    start_predicates: np.ndarray  # bool [M]
    goal: np.ndarray  # int64 [N], all -1 for explore
    epsilon: float
    evaluation: bool  # evaluation run (epsilon = min_epsilon, counts for success rate)


class RMaxPlanner:
    """The L1 learner. All constants from the paper are configurable.

    Args:
        num_attributes: N attributes per abstract state.
        num_predicates: M predicates.
        m: tries before an option is known (paper: 100).
        n_explore: executions before a state's explore option retires (paper: 100).
        rmax: R-Max reward (optimistic value rmax / (1 - gamma)).
        gamma: L1 discount.
        vi_tol: value-iteration stopping tolerance (max value change per sweep).
        vi_max_iters: cap on sweeps per replan.
        eval_fraction: share of option runs that are evaluation runs (paper: periodic).
        success_window: evaluation runs kept per option for its success rate.
        min_epsilon: epsilon of evaluation runs and floor of every option's epsilon (0.01).
        head_capacity: number of L0 heads (explore head 0 plus discovered options).
        seed: seed of the tie-breaking / evaluation-run RNG.
        joint_attributes: groups of attribute indices that form one attribute of the paper in
            option differences (room and sector: its "location"); see ``diff_between``.
        m_weak: tries an option with a recent evaluation success rate below ``weak_success``
            keeps its R-Max value (``None`` = m, the paper; see :class:`ValueIteration`).
        weak_success: the success rate below which an option is weak.
        explore_scope: ``"state"`` (the paper: every state has its own N_explore runs) or
            ``"local"`` (states an explore run cannot tell apart share them; needs a joint
            location group, :mod:`daqn.planner.explore_scope`). With shared budgets a state
            can be *stranded*: no explore run, unknown option or reward is reachable from it
            in this episode (the options still to try start where only a new episode goes,
            e.g. "open the start room's door" after its key is used), and greedy option runs
            would walk known, safe moves until the episode's step limit. There it explores
            instead (a random run that ends the episode sooner or finds something new). And
            once nothing is left to try anywhere, every budget grows by N_explore.
        unseen_states: ``"stay"``: a known option's outcome into a state never seen counts as no
            move. ``"predicted"``: such states join the model as soon as a known option's outcome
            that does not always end the episode leads to them from a state reached (or itself
            predicted), so the planner plans through key configurations it has not walked yet
            and explores where they differ; needs ``predicates``.
        predicates: the abstraction's predicates of an abstract state (``Projection.predicates``),
            for predicted states.
        outcomes: ``"pooled"`` (the paper: an option's outcome distribution is one for every
            state it applies to) or ``"per_state"`` (shrunk towards the runs from each state,
            ``ValueIteration``'s ``outcome_prior``).
        eval_options: the options evaluation runs plan over: ``"known"`` (m tries) or
            ``"tried"`` (every option tried, with its empirical outcomes: the original
            implementation's evaluation; ``ValueIteration``'s ``eval_min_tries``).
    """

    def __init__(self, num_attributes: int, num_predicates: int, m: int = 100, n_explore: int = 100,
                 rmax: float = 1.0, gamma: float = 0.99, vi_tol: float = 1e-4, vi_max_iters: int = 1000,
                 eval_fraction: float = 0.1, success_window: int = 10, min_epsilon: float = 0.01,
                 head_capacity: int = 300, seed: int = 0, joint_attributes: tuple = (),
                 m_weak: int | None = None, weak_success: float = 0.5, explore_scope: str = "state",
                 outcomes: str = "pooled", unseen_states: str = "stay", predicates=None,
                 eval_options: str = "known"):
        if not 0.0 <= eval_fraction <= 1.0:
            raise ValueError(f"RMaxPlanner: eval_fraction must be in [0, 1], got {eval_fraction}")
        if not 0.0 <= min_epsilon <= 1.0:
            raise ValueError(f"RMaxPlanner: min_epsilon must be in [0, 1], got {min_epsilon}")
        if head_capacity < 1:
            raise ValueError(f"RMaxPlanner: head_capacity must be >= 1, got {head_capacity}")
        if success_window < 1:
            raise ValueError(f"RMaxPlanner: success_window must be >= 1, got {success_window}")
        self.config = dict(num_attributes=num_attributes, num_predicates=num_predicates, m=m,
                           n_explore=n_explore, rmax=rmax, gamma=gamma, vi_tol=vi_tol,
                           vi_max_iters=vi_max_iters, eval_fraction=eval_fraction,
                           success_window=success_window, min_epsilon=min_epsilon,
                           head_capacity=head_capacity, seed=seed, m_weak=m_weak,
                           weak_success=weak_success, explore_scope=explore_scope, outcomes=outcomes,
                           unseen_states=unseen_states, eval_options=eval_options)
        self.joint = tuple(tuple(sorted(int(i) for i in g)) for g in joint_attributes)
        self.config["joint_attributes"] = [list(g) for g in self.joint]
        for group in self.joint:
            if any(not 0 <= i < num_attributes for i in group):
                raise ValueError(f"RMaxPlanner: joint attribute group {group} outside 0..{num_attributes - 1}")
        if explore_scope not in EXPLORE_SCOPES:
            raise ConfigError(f"RMaxPlanner: explore_scope={explore_scope!r} is unknown; choose one of "
                             f"{', '.join(EXPLORE_SCOPES)}")
        if outcomes not in OUTCOME_MODELS:
            raise ConfigError(f"RMaxPlanner: outcomes={outcomes!r} is unknown; choose one of "
                             f"{', '.join(OUTCOME_MODELS)}")
        if unseen_states not in UNSEEN_STATES:
            raise ConfigError(f"RMaxPlanner: unseen_states={unseen_states!r} is unknown; choose one of "
                             f"{', '.join(UNSEEN_STATES)}")
        if eval_options not in EVAL_OPTIONS:
            raise ConfigError(f"RMaxPlanner: eval_options={eval_options!r} is unknown; choose one of "
                             f"{', '.join(EVAL_OPTIONS)}")
        self.predicates = predicates if unseen_states == "predicted" else None
        self._predicted_key = None
        self.predicted_states = 0  # states added by prediction (unseen_states=predicted)
        location = None
        self.shared_explore = explore_scope != "state"
        if self.shared_explore:
            # the location is the joint group (room, sector); an abstraction without one (a user's
            # quadrants) has no objects to leave out: every state is its own location
            location = self.joint[0] if self.joint and self.joint[0] else tuple(range(num_attributes))
        self.model = FactoredModel(num_attributes, num_predicates, success_window)
        self.vi = ValueIteration(gamma, rmax, m, n_explore, vi_tol, vi_max_iters, m_weak, weak_success,
                                 explore_location=location, outcome_prior=OUTCOME_MODELS[outcomes],
                                 eval_min_tries=1 if eval_options == "tried" else None)
        self.eval_fraction, self.min_epsilon = float(eval_fraction), float(min_epsilon)
        self.head_capacity = int(head_capacity)
        self.rng = np.random.default_rng(seed)
        self.evaluate_mode = False
        self.option_runs = 0
        self.stranded_runs = 0  # explore runs started because nothing was reachable (explore_scope=local)
        self.explore_rounds = 1  # explore budgets are explore_rounds * n_explore (explore_scope=local)
        self._V = {True: np.zeros(0), False: np.zeros(0)}  # keyed by "optimistic"
        self._Q = {True: np.zeros(0), False: np.zeros(0)}
        self._dirty = {True: True, False: True}
        self.last_sweeps = 0
        self.last_replan_ms = 0.0

    # ---------------------------------------------------------------- planning
    def observe_state(self, abstract, predicates, alive: bool = True) -> int:
        """Index of an abstract state, adding it on its first visit; ``alive=False``: seen only
        as the end of an episode so far (see ``FactoredModel.alive``)."""
        n = self.model.num_states
        idx = self.model.add_state(abstract, predicates)
        if self.model.num_states != n:
            self._dirty[True] = self._dirty[False] = True
        if alive:
            self.model.alive[idx] = True
        return idx

    def _add_predicted_states(self) -> None:
        """unseen_states=predicted: add every never-seen state that a known option's live outcome
        leads to from a state reached or predicted, until none is left (a closure: each new
        state brings its own applicable options). Runs when the model's structure or its known
        options changed."""
        m = self.model
        if self.predicates is None:
            return
        while True:
            known = self.vi.known_options(m, m.tries.view().astype(np.float64), True)
            key = (m.structure_version, int(known.sum()))
            if key == self._predicted_key:
                return
            self._predicted_key = key
            a = self.vi._structure(m)  # the entry arrays of this structure, cached for the solve that follows
            e_pair, e_out = a["entry_pair"], a["entry_outcome"]
            count, term = m.outcome_count.view()[e_out], m.outcome_terminal.view()[e_out]
            live = ((a["entry_next"] == UNDISCOVERED) & known[a["entry_option"]] & (count > term)
                    & m.alive.view()[a["pair_state"][e_pair]]) if len(e_pair) else np.zeros(0, bool)
            new = {apply_diff(m.state_attrs[m.pair_state[e_pair[e]]], m.outcome_diff[e_out[e]])
                   for e in np.flatnonzero(live)}
            for target in new:
                self.observe_state(target, self.predicates(np.asarray(target, np.int64)))
            self.predicted_states += len(new)

    def _renew_spent_budgets(self) -> None:
        """explore_scope=local: once no explore run, unknown option or reward is left at any state
        reached alive, every explore budget grows by N_explore (shared budgets give a
        hard-to-leave location N_explore random runs in all, where per-state budgets gave it one
        N_explore per key configuration; a known reward is exploited, not explored past).
        Explore runs a stranded state took beyond its budget count against its later rounds:
        they were random runs from there too."""
        m, vi = self.model, self.vi
        # with no state reached alive yet no new budget could ever be drawn on (nor end the loop)
        if not self.shared_explore or not m.alive.view().any() or vi.n_explore == 0:
            return
        while not vi.optimism_sources(m).any():
            self._new_explore_round()

    def _new_explore_round(self) -> None:
        """Every explore budget grows by N_explore (explore_scope=local)."""
        self.explore_rounds += 1
        self.vi.n_explore = self.config["n_explore"] * self.explore_rounds
        self._dirty[True] = True

    def _stranded(self, state: int, best_q: float) -> bool:
        """explore_scope=local: the best option is worth next to nothing (< 1% of R-Max) and no
        explore run, unknown option or reward is reachable from ``state`` over known options.
        Such a state explores; at an episode's start it means every source left is out of reach
        for good (a rarely reached key configuration's last explore run), so budgets grow."""
        return (self.shared_explore and best_q < 0.01 * self.vi.vmax
                and not self.vi.reaches_optimism(self.model, state))

    def replan(self, optimistic: bool = True) -> None:
        """Warm-started value iteration (R-Max when optimistic, else evaluation planning)."""
        t0 = time.perf_counter()
        if optimistic:
            self._add_predicted_states()
            self._renew_spent_budgets()
        V, Q, sweeps = self.vi.solve(self.model, self._V[optimistic], optimistic)
        self._V[optimistic], self._Q[optimistic], self._dirty[optimistic] = V, Q, False
        self.last_sweeps, self.last_replan_ms = sweeps, (time.perf_counter() - t0) * 1e3

    def _planned(self, optimistic: bool) -> tuple[np.ndarray, np.ndarray]:
        if self._dirty[optimistic] or len(self._V[optimistic]) != self.model.num_states:
            self.replan(optimistic)
        return self._V[optimistic], self._Q[optimistic]

    def values(self, evaluate: bool = False) -> np.ndarray:
        """V [S] over discovered states (index order of ``model.state_attrs``)."""
        return self._planned(not evaluate)[0].copy()

    def q_values(self, abstract, predicates, evaluate: bool = False) -> dict[int, float]:
        """Q of every candidate option at a state (EXPLORE included when available)."""
        s = self.observe_state(abstract, predicates)
        optimistic = not evaluate
        _, Q = self._planned(optimistic)
        out = {}
        usable = None if optimistic else self.vi.known_options(self.model, self.model.tries.view(), optimistic=False)
        for p in self.model.state_pairs[s]:
            o = self.model.pair_option[p]
            if optimistic or usable[o]:
                out[o] = float(Q[p])
        if optimistic and self.vi.explore_active(self.model)[s]:
            out[EXPLORE] = self.vi.vmax
        return out

    def epsilon_of(self, option: int) -> float:
        """L0 epsilon of an option: 1 - recent evaluation success rate, floored at min_epsilon."""
        if option == EXPLORE:
            return 1.0
        rate = self.model.success_rate(option)
        return 1.0 if rate is None else max(self.min_epsilon, 1.0 - rate)

    def choose(self, abstract, predicates, evaluate: bool | None = None,
               episode_start: bool = False) -> OptionChoice:
        """Greedy option at ``abstract`` (random tie-breaking); evaluation mode plans over known
        options only and falls back to explore where none is known. ``episode_start``: the
        state an episode begins in (explore_scope=local renews the budgets when nothing worth
        trying is reachable even from there, see :meth:`_stranded`)."""
        evaluate = self.evaluate_mode if evaluate is None else bool(evaluate)
        q = self.q_values(abstract, predicates, evaluate)
        s = self.model.state_index[tuple(int(v) for v in np.asarray(abstract).reshape(-1))]
        stranded = bool(q) and not evaluate and self._stranded(s, max(q.values()))
        if stranded and episode_start and self.config["n_explore"] > 0:
            self._new_explore_round()
            q = self.q_values(abstract, predicates, evaluate)
            stranded = self._stranded(s, max(q.values()))
        if q:
            opts = np.fromiter(q.keys(), np.int64, len(q))
            vals = np.fromiter(q.values(), np.float64, len(q))
            best = vals.max()
            ties = opts[vals >= best - 1e-9 * max(1.0, abs(best))]
            option = int(ties[self.rng.integers(len(ties))]) if len(ties) > 1 else int(ties[0])
            if stranded:
                option = EXPLORE
                self.stranded_runs += 1
        else:
            option = EXPLORE
        start = np.asarray(self.model.state_attrs[s], np.int64)
        preds = np.asarray(self.model.state_preds[s], bool)
        if option == EXPLORE:
            goal, eps, ev = np.full_like(start, -1), 1.0, False
        else:
            goal = np.asarray(apply_diff(start, self.model.option_diff[option]), np.int64)
            ev = evaluate or bool(self.rng.random() < self.eval_fraction)
            eps = self.min_epsilon if ev else self.epsilon_of(option)
        return OptionChoice(option, head_of(option), s, start, preds, goal, eps, ev)

    def choice_for(self, abstract, predicates, option: int, evaluation: bool = False) -> OptionChoice:
        """An OptionChoice for a given option (scripted runs, tests); the option must apply."""
        s = self.observe_state(abstract, predicates)
        start = np.asarray(self.model.state_attrs[s], np.int64)
        preds = np.asarray(self.model.state_preds[s], bool)
        if option == EXPLORE:
            return OptionChoice(EXPLORE, EXPLORE_HEAD, s, start, preds, np.full_like(start, -1), 1.0, False)
        if option not in self.model.applicable_options(s):
            raise ValueError(f"RMaxPlanner.choice_for: option {option} does not apply at state {tuple(start)}")
        goal = np.asarray(apply_diff(start, self.model.option_diff[option]), np.int64)
        eps = self.min_epsilon if evaluation else self.epsilon_of(option)
        return OptionChoice(option, head_of(option), s, start, preds, goal, eps, bool(evaluation))

    # ---------------------------------------------------------------- learning
    def _discover(self, diff, predicates) -> int:
        o = self.model.find_option(diff, predicates)
        if o is not None:
            return o
        k = self.model.num_options
        if head_of(k) >= self.head_capacity:
            raise HeadCapacityError(
                f"RMaxPlanner: discovering option {k} needs L0 head {head_of(k)}, but head_capacity="
                f"{self.head_capacity} allows heads 0..{self.head_capacity - 1}; raise it for the planner "
                f"and the Q-network together, e.g. agent.network.head_capacity={2 * self.head_capacity} "
                f"(a stopped run resumes from its checkpoint with the larger value: same command plus "
                f"resume=true)"
            )
        return self.model.add_option(diff, predicates)

    def record(self, choice: OptionChoice, reward: float, end_abstract, end_predicates,
               terminal: bool) -> dict:
        """L1 experience <s_init, option, summed env reward, F(s_term), terminal>: update the
        model (discovering the end state and the realised option) and replan.

        Returns ``{"diff", "success", "new_state", "new_option"}``.
        """
        n_states, n_opts = self.model.num_states, self.model.num_options
        end = self.observe_state(end_abstract, end_predicates, alive=not terminal)
        diff = diff_between(choice.start, self.model.state_attrs[end], self.joint)
        success = False
        if choice.option == EXPLORE:
            self.model.explore_count[choice.start_index] += 1
        else:
            # counted for its start state too (per-state outcomes, the report's per-pair windows)
            success = self.model.record_outcome(choice.option, diff, reward, terminal, choice.evaluation,
                                                 start=choice.start_index)
        if diff:
            self._discover(diff, choice.start_predicates)
        self.model.record_transition(choice.start_index, end, choice.option)
        self.option_runs += 1
        self._dirty[True] = self._dirty[False] = True
        self.replan(True)
        return {"diff": diff, "success": success, "new_state": self.model.num_states > n_states,
                "new_option": self.model.num_options > n_opts}

    # ---------------------------------------------------------------- reporting
    def stats(self) -> dict:
        """Scalars for logging."""
        m = self.model
        rates = [r for r in (m.success_rate(o) for o in range(m.num_options)) if r is not None]
        active = self.vi.explore_active(m) if m.num_states else np.zeros(0, bool)
        return {
            "l1_states": m.num_states,
            "l1_options": m.num_options,
            "l1_known_options": int(sum(t >= self.vi.m for t in m.tries)),
            "l1_pairs": len(m.pair_state),
            "option_success_mean": float(np.mean(rates)) if rates else float("nan"),
            "explore_options_left": int(active.sum()),
            "option_runs": self.option_runs,
            "stranded_runs": self.stranded_runs,
            "explore_rounds": self.explore_rounds,
            "predicted_states": self.predicted_states,
            "vi_sweeps": self.last_sweeps,
            "vi_ms": self.last_replan_ms,
        }

    @classmethod
    def from_config(cls, config: dict) -> "RMaxPlanner":
        """A planner built from a checkpoint's ``config``; settings of switches retired since
        the checkpoint was written are dropped, so the report loads runs of older versions."""
        params = inspect.signature(cls).parameters
        return cls(**{k: v for k, v in config.items() if k in params})

    def state_dict(self) -> dict:
        """Picklable plain python / numpy checkpoint."""
        return {
            "config": dict(self.config),
            "model": self.model.state_dict(),
            "rng": self.rng.bit_generator.state,
            "option_runs": self.option_runs,
            "stranded_runs": self.stranded_runs,
            "explore_rounds": self.explore_rounds,
            "predicted_states": self.predicted_states,
            "evaluate_mode": self.evaluate_mode,
            "V": {k: v.copy() for k, v in self._V.items()},
        }

    def load_state_dict(self, sd: dict) -> None:
        for key in ("num_attributes", "num_predicates"):
            if sd["config"][key] != self.config[key]:
                raise ValueError(
                    f"RMaxPlanner.load_state_dict: checkpoint has {key}={sd['config'][key]}, "
                    f"this planner {self.config[key]}"
                )
        self.model = FactoredModel.from_state_dict(sd["model"])
        self.vi._version = self.vi._groups_key = None
        self.rng.bit_generator.state = sd["rng"]
        self.option_runs = sd["option_runs"]
        self.stranded_runs = sd.get("stranded_runs", 0)
        self.predicted_states = sd.get("predicted_states", 0)
        self._predicted_key = None
        # grown budgets belong to shared ones: a run resumed with explore_scope=state starts over at N
        self.explore_rounds = sd.get("explore_rounds", 1) if self.shared_explore else 1
        self.vi.n_explore = self.config["n_explore"] * self.explore_rounds
        self.evaluate_mode = sd["evaluate_mode"]
        self._V = {k: np.asarray(v, np.float64).copy() for k, v in sd["V"].items()}
        self._dirty = {True: True, False: True}
