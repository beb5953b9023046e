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

from daqn.planner.model import FactoredModel, diff_between
from daqn.planner.strategies import STRATEGIES, PlannerStrategies
from daqn.planner.value_iteration import ValueIteration

EXPLORE = -1  # option id of a state's explore option
EXPLORE_HEAD = 0  # the L0 head every explore option shares


def head_of(option: int) -> int:
    """The L0 head of a planner option: explore options share head 0, option k has head k + 1."""
    return EXPLORE_HEAD if option == EXPLORE else option + 1


def heads_needed(num_options: int) -> int:
    """L0 heads that ``num_options`` discovered options and the explore head take."""
    return num_options + 1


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
        counted_attributes: indices of the counter attributes (keys held), whose changes are
            amounts under ``option_diffs=counted`` (:mod:`daqn.planner.diffs`).
        m_weak: tries an option with a recent evaluation success rate below ``weak_success``
            keeps its R-Max value (``None`` = m, the paper; see :class:`ValueIteration`).
        weak_success: the success rate below which an option is weak.
        strategies: the planner's research variants (:class:`~daqn.planner.strategies.PlannerStrategies`:
            who shares an explore budget, the outcome model, what a never-seen state is worth,
            the options evaluation runs plan over); ``None``: the paper's. A preset picks them by
            name (``PlannerStrategies.named``); the checkpoint's config keeps the names.
    """

    def __init__(self, num_attributes: int, num_predicates: int, m: int = 100, n_explore: int = 100,
                 rmax: float = 1.0, gamma: float = 0.99, vi_tol: float = 1e-4, vi_max_iters: int = 1000,
                 eval_fraction: float = 0.1, success_window: int = 10, min_epsilon: float = 0.01,
                 head_capacity: int = 300, seed: int = 0, joint_attributes: tuple = (),
                 counted_attributes: tuple = (),
                 m_weak: int | None = None, weak_success: float = 0.5,
                 strategies: PlannerStrategies | None = None):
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
                           weak_success=weak_success)
        self.joint = tuple(tuple(sorted(int(i) for i in g)) for g in joint_attributes)
        self.config["joint_attributes"] = [list(g) for g in self.joint]
        for group in self.joint:
            if any(not 0 <= i < num_attributes for i in group):
                raise ValueError(f"RMaxPlanner: joint attribute group {group} outside 0..{num_attributes - 1}")
        counters = tuple(sorted(int(i) for i in counted_attributes))
        located = {i for group in self.joint for i in group}
        if any(not 0 <= i < num_attributes or i in located for i in counters):
            raise ValueError(f"RMaxPlanner: counted attributes {list(counters)} must be indices in "
                             f"0..{num_attributes - 1} outside the joint groups {[list(g) for g in self.joint]}")
        self.config["counted_attributes"] = list(counters)
        strategies = PlannerStrategies() if strategies is None else strategies
        self.config.update(strategies.names())
        self.strategies = strategies.bind(num_attributes, self.joint, counters)
        self.predicted_states = 0  # states added by prediction (unseen_states=predicted)
        self.model = FactoredModel(num_attributes, num_predicates, success_window, self.strategies.diffs)
        self.vi = ValueIteration(gamma, rmax, m, n_explore, vi_tol, vi_max_iters, m_weak, weak_success,
                                 strategies=self.strategies)
        self.eval_fraction, self.min_epsilon = float(eval_fraction), float(min_epsilon)
        self.head_capacity = int(head_capacity)
        self.rng = np.random.default_rng(seed)
        self.evaluate_mode = False
        self.option_runs = 0
        self.stranded_runs = 0  # explore runs started because nothing was reachable (shared budgets)
        self.explore_rounds = 1  # explore budgets are explore_rounds * n_explore (shared budgets)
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

    def new_explore_round(self) -> None:
        """Every explore budget grows by N_explore (shared budgets, once nothing is left to try)."""
        self.explore_rounds += 1
        self.vi.n_explore = self.config["n_explore"] * self.explore_rounds
        self._dirty[True] = True

    def replan(self, optimistic: bool = True) -> None:
        """Warm-started value iteration (R-Max when optimistic, else evaluation planning)."""
        t0 = time.perf_counter()
        if optimistic:
            self.strategies.unseen.expand(self)
            self.strategies.budgets.renew_spent(self)
            self.strategies.weak.renew(self)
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
        state an episode begins in (shared budgets grow when nothing worth trying is reachable
        even from there, see ``SharedExploreBudgets.stranded``)."""
        evaluate = self.evaluate_mode if evaluate is None else bool(evaluate)
        q = self.q_values(abstract, predicates, evaluate)
        s = self.model.state_index[tuple(int(v) for v in np.asarray(abstract).reshape(-1))]
        budgets = self.strategies.budgets
        stranded = bool(q) and not evaluate and budgets.stranded(self, s, max(q.values()))
        if stranded and episode_start and self.config["n_explore"] > 0:
            self.new_explore_round()
            q = self.q_values(abstract, predicates, evaluate)
            stranded = budgets.stranded(self, s, max(q.values()))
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
            goal = np.asarray(self.model.goal_of(s, option), np.int64)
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
        goal = np.asarray(self.model.goal_of(s, option), np.int64)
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
        if choice.option != EXPLORE:
            self.strategies.weak.tried(choice.option, self.option_runs)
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
        names = {k: config[k] for k in STRATEGIES if k in config}
        return cls(**{k: v for k, v in config.items() if k in params}, strategies=PlannerStrategies.named(**names))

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
            "weak_options": self.strategies.weak.state_dict(),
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
        self.model = FactoredModel.from_state_dict(sd["model"], self.strategies.diffs)
        self.vi.reset()
        self.rng.bit_generator.state = sd["rng"]
        self.option_runs = sd["option_runs"]
        self.stranded_runs = sd.get("stranded_runs", 0)
        self.predicted_states = sd.get("predicted_states", 0)
        self.strategies.weak.load_state_dict(sd.get("weak_options", {}), self.option_runs)
        # grown budgets belong to shared ones: a run resumed with explore_scope=state starts over at N
        self.explore_rounds = sd.get("explore_rounds", 1) if self.strategies.budgets.shared else 1
        self.vi.n_explore = self.config["n_explore"] * self.explore_rounds
        self.evaluate_mode = sd["evaluate_mode"]
        self._V = {k: np.asarray(v, np.float64).copy() for k, v in sd["V"].items()}
        self._dirty = {True: True, False: True}
