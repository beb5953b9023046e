"""The L1 planner as TorchRL pieces: a policy module that closes and starts options, a batch-side recorder.

With the env's :class:`~daqn.abstraction.option_keys.OptionKeysTransform` (``make_env``
installs it) carrying the option keys from step to step and counting ``option_steps`` /
``option_return``, a stock TorchRL collector runs DAQN:

* :class:`PlannerPolicy` goes before the L0 policy. Where the running option ended at the last
  step (``option_done`` / ``option_truncated``, carried to the root by ``step_mdp``) it hands the
  planner that run, <start, option, summed env reward, F(s_term), not terminal>, as the paper's
  Algorithm 1 does at the step; then, there and after a reset (``option_id == NO_OPTION``, or
  ``is_init`` when an ``InitTracker`` is there), it calls ``planner.choose`` and writes the option
  keys. Elsewhere the running option's keys stay.
* :class:`OptionRecorder` runs on each collected batch, in the process that owns the planner. A
  run that ends with its episode is gone from the root after the reset, so the recorder hands
  the planner those (terminal or truncated with the episode), in time order. Beside a policy that
  does not record (``PlannerPolicy(planner, record=False)``, e.g. the copies in a multi-process
  collector's workers) it records every run: ``OptionRecorder(planner, episode_ends_only=False)``.

Both count into one :class:`OptionRuns` (runs, successes, failures by kind, episodes).

Example:
    >>> from torchrl.collectors import Collector
    >>> planner_policy = PlannerPolicy(planner)
    >>> collector = Collector(env, Sequence(planner_policy, l0_policy), frames_per_batch=64, total_frames=640)
    >>> recorder = OptionRecorder(planner, runs=planner_policy.runs)
    >>> for batch in collector:
    ...     recorder(batch)           # the runs that ended with an episode

Multi-process collectors (``MultiSyncCollector``): each worker holds a copy of the planner in
its policy, ``PlannerPolicy(planner, record=False, sync=sync)``; the main process records every
run from the batches and publishes the planner through a :class:`~daqn.planner.sync.PlannerSync`,
which the copies reload before choosing (``agent.worker_policy(sync)`` builds that policy).
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from daqn.abstraction.option_keys import NO_OPTION, OPTION_KEYS
from daqn.planner.planner import EXPLORE, OptionChoice, RMaxPlanner

__all__ = ["PlannerPolicy", "OptionRecorder", "OptionRuns", "Sequence", "record_finished_options", "choice_from_row"]

_WRITTEN = OPTION_KEYS  # every option key the env declares is written when an option starts


def _flags(td: TensorDictBase, key, n: int) -> np.ndarray:
    """A bool key as a numpy array [n] (False when absent)."""
    value = td.get(key, None)
    if value is None:
        return np.zeros(n, bool)
    return value.reshape(n, -1).cpu().numpy().any(-1)


#: the option keys that say which run a row belongs to (what :func:`choice_from_row` reads)
_CHOICE_KEYS = ("head", "option_id", "option_start", "option_start_predicates", "option_goal", "epsilon",
                "option_eval")


class OptionRuns:
    """The option runs handed to a planner, counted: ``option_runs``, ``option_successes``,
    ``episodes`` and ``option_failures`` ((start state index, option, "terminated" / "timeout" /
    "other") -> count, discovered options only; in a single-life grid world "terminated" without
    success is a death)."""

    def __init__(self):
        self.option_runs = 0
        self.option_successes = 0
        self.episodes = 0
        self.option_failures: Counter = Counter()

    def record(self, planner: RMaxPlanner, choice: OptionChoice, reward: float, end_abstract, end_predicates,
               terminal: bool, timeout: bool) -> dict:
        """``planner.record`` the run and count it; returns the planner's info."""
        info = planner.record(choice, reward, end_abstract, end_predicates, terminal)
        self.option_runs += 1
        self.option_successes += int(info["success"])
        if not info["success"] and choice.option != EXPLORE:
            how = "terminated" if terminal else "timeout" if timeout else "other"
            self.option_failures[(choice.start_index, choice.option, how)] += 1
        return info


class PlannerPolicy(TensorDictModuleBase):
    """Closes the ended options and starts the next ones in a TensorDict of batch ``[]`` or ``[B]``.

    Args:
        planner: the L1 agent (:class:`RMaxPlanner`).
        evaluate: plan without optimism over known options (evaluation runs).
        record: hand the planner the runs that ended at the last step (see the module
            docstring); False in a copy that must not learn (a multi-process collector's worker).
        runs: the :class:`OptionRuns` to count into (a fresh one by default: ``self.runs``).
        sync: a :class:`~daqn.planner.sync.PlannerSync` to reload the learner's planner from
            before choosing (a worker's copy).

    Reads ``abstract``, ``predicates``, the option keys, ``option_done``, ``option_truncated``
    (and ``is_init`` when present); writes the option keys of
    :mod:`daqn.abstraction.option_keys` for the envs that start an option (``option_steps`` and
    ``option_return`` at 0). ``choices`` holds the last :class:`OptionChoice` per env.
    """

    in_keys = ["abstract", "predicates", "option_done", "option_truncated", *_WRITTEN]
    out_keys = list(_WRITTEN)

    def __init__(self, planner: RMaxPlanner, evaluate: bool = False, record: bool = True,
                 runs: OptionRuns | None = None, sync=None):
        super().__init__()
        self.planner, self.evaluate, self.record, self.sync = planner, bool(evaluate), bool(record), sync
        self.runs = OptionRuns() if runs is None else runs
        self.choices: list[OptionChoice | None] = []
        self.options_started = 0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.batch_size
        if len(shape) > 1:
            raise ValueError(f"PlannerPolicy: batch must be [] or [B], got {list(shape)}")
        n = int(shape[0]) if len(shape) else 1
        option_id = tensordict.get("option_id", None)
        if option_id is None:
            raise KeyError("PlannerPolicy: 'option_id' missing; the env needs an OptionKeysTransform "
                           "(make_env installs it)")
        fresh = option_id.reshape(n).cpu().numpy() == NO_OPTION  # reset: no option chosen yet
        episode_start = fresh | _flags(tensordict, "is_init", n)
        truncated = _flags(tensordict, "option_truncated", n)
        need = episode_start | _flags(tensordict, "option_done", n) | truncated
        if len(self.choices) != n:
            self.choices = [None] * n
        if not need.any():
            return tensordict
        cfg = self.planner.config
        abstract = tensordict.get("abstract").reshape(n, cfg["num_attributes"]).cpu().numpy()
        preds = tensordict.get("predicates").reshape(n, cfg["num_predicates"]).cpu().numpy()
        if self.sync is not None:
            self.sync.refresh(self.planner)
        closing = need & ~episode_start
        if self.record and closing.any():  # the runs that ended at the last step, in env order
            rows = _rows(tensordict, (*_CHOICE_KEYS, "option_return"), n)
            for b in np.flatnonzero(closing):
                row = {k: v[b] for k, v in rows.items()}
                self.runs.record(self.planner, choice_from_row(self.planner, row), float(row["option_return"]),
                                 abstract[b], preds[b], terminal=False, timeout=bool(truncated[b]))
        values = {}
        for key in _WRITTEN:  # copies: never write in place into tensors the env or a batch may hold
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(f"PlannerPolicy: {key!r} missing; the env needs an OptionKeysTransform")
            values[key] = value.reshape((n,) + value.shape[len(shape):]).clone()
        for b in np.flatnonzero(need):
            c = self.planner.choose(abstract[b], preds[b], evaluate=self.evaluate,
                                    episode_start=bool(episode_start[b]))
            self.choices[b] = c
            row = {"head": c.head, "option_id": c.option, "option_start": torch.as_tensor(c.start),
                   "option_start_predicates": torch.as_tensor(c.start_predicates),
                   "option_goal": torch.as_tensor(c.goal), "epsilon": c.epsilon, "option_eval": c.evaluation,
                   "option_steps": 0, "option_return": 0.0}
            for key, value in row.items():
                values[key][b] = value
            self.options_started += 1
        tensordict.update({k: v.reshape(shape + v.shape[1:]) for k, v in values.items()})
        return tensordict


def _rows(td: TensorDictBase, keys, n: int) -> dict:
    """``{key: numpy array [n, ...]}`` of ``td``'s entries (batch ``[]`` or ``[n]``)."""
    out = {}
    for key in keys:
        value = td.get(key)
        out[key] = value.reshape(n, *value.shape[td.batch_dims:]).cpu().numpy()
    return out


class Sequence(TensorDictModuleBase):
    """Calls TensorDict modules (or plain callables, such as the oracle L0) in order: a
    ``TensorDictSequential`` without its key selection, which the acting loop does not need."""

    def __init__(self, *modules):
        super().__init__()
        self.modules_ = torch.nn.ModuleList([m for m in modules if isinstance(m, torch.nn.Module)])
        self.steps = tuple(modules)
        self.in_keys = sorted({k for m in modules for k in getattr(m, "in_keys", ())}, key=str)
        self.out_keys = sorted({k for m in modules for k in getattr(m, "out_keys", ())}, key=str)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for step in self.steps:
            tensordict = step(tensordict)
        return tensordict


def choice_from_row(planner: RMaxPlanner, row: dict) -> OptionChoice:
    """The :class:`OptionChoice` a row of option keys (numpy values of one env step) stands for.

    ``start_index`` is the planner's index of (``option_start``, ``option_start_predicates``),
    added when this planner has not seen that state (a worker's planner copy chose there).
    """
    start = np.asarray(row["option_start"], np.int64).reshape(-1)
    preds = np.asarray(row["option_start_predicates"], bool).reshape(-1)
    index = planner.observe_state(start, preds)
    return OptionChoice(option=int(row["option_id"]), head=int(row["head"]), start_index=index, start=start,
                        start_predicates=preds, goal=np.asarray(row["option_goal"], np.int64).reshape(-1),
                        epsilon=float(row["epsilon"]), evaluation=bool(row["option_eval"]))


class RunCounts:
    """``option_runs``, ``option_successes``, ``episodes``, ``option_failures`` read from ``self.runs``."""

    runs: OptionRuns

    @property
    def option_runs(self) -> int:
        return self.runs.option_runs

    @property
    def option_successes(self) -> int:
        return self.runs.option_successes

    @property
    def episodes(self) -> int:
        return self.runs.episodes

    @property
    def option_failures(self) -> Counter:
        return self.runs.option_failures


class OptionRecorder(RunCounts):
    """Hands the planner the option runs that end in collected batches, in the planner's process.

    Call it on each batch (``[T]`` or ``[B, T]``) in collection order. For every step, in time
    order (env by env within a step), whose ``("next", option_done | option_truncated | done)``
    is set and whose option is a planner option (``option_id != NO_OPTION``), it calls
    ``planner.record(choice, reward=("next", "option_return"), end_abstract=("next", "abstract"),
    end_predicates=("next", "predicates"), terminal=("next", "terminated"))``, the choice rebuilt
    from the step's option keys (:func:`choice_from_row`).

    Args:
        planner: the L1 agent.
        episode_ends_only: record only the runs that end with their episode (``("next", "done")``),
            the ones a recording :class:`PlannerPolicy` cannot see; False beside a policy that
            does not record.
        runs: the :class:`OptionRuns` to count into (share the policy's: ``policy.runs``).

    Its counts are ``runs``'s: ``option_runs``, ``option_successes``, ``episodes``,
    ``option_failures`` ("timeout" = ended by ``option_truncated``).
    """

    def __init__(self, planner: RMaxPlanner, episode_ends_only: bool = True, runs: OptionRuns | None = None):
        self.planner, self.episode_ends_only = planner, bool(episode_ends_only)
        self.runs = OptionRuns() if runs is None else runs

    def __call__(self, batch: TensorDictBase) -> list[dict]:
        """Record the batch's finished options; returns ``planner.record``'s infos, in order."""
        if batch.batch_dims == 1:
            batch = batch.unsqueeze(0)
        if batch.batch_dims != 2:
            raise ValueError(f"OptionRecorder: batch must be [T] or [B, T], got {list(batch.shape)}")
        B, T = batch.shape
        nxt = batch.get("next")

        def flag(td, key):
            value = td.get(key, None)
            if value is None:
                return np.zeros((B, T), bool)
            return value.reshape(B, T, -1).cpu().numpy().any(-1)

        done = flag(nxt, "done")
        terminated = flag(nxt, "terminated") if nxt.get("terminated", None) is not None else done
        truncated_option = flag(nxt, "option_truncated")
        ended = done if self.episode_ends_only else flag(nxt, "option_done") | truncated_option | done
        ended = ended & (batch.get("option_id").reshape(B, T).cpu().numpy() != NO_OPTION)
        self.runs.episodes += int(done.sum())
        if not ended.any():
            return []
        flat = batch.reshape(B * T)
        cols = _rows(flat, _CHOICE_KEYS, B * T)
        n, m = self.planner.config["num_attributes"], self.planner.config["num_predicates"]
        end_abs = nxt.get("abstract").reshape(B, T, n).cpu().numpy()
        end_pred = nxt.get("predicates").reshape(B, T, m).cpu().numpy()
        ret = nxt.get("option_return").reshape(B, T).cpu().numpy()
        infos = []
        for t in range(T):
            for b in np.flatnonzero(ended[:, t]):
                choice = choice_from_row(self.planner, {k: v[b * T + t] for k, v in cols.items()})
                infos.append(self.runs.record(self.planner, choice, float(ret[b, t]), end_abs[b, t], end_pred[b, t],
                                              terminal=bool(terminated[b, t]), timeout=bool(truncated_option[b, t])))
        return infos


def record_finished_options(planner: RMaxPlanner, batch: TensorDictBase) -> list[dict]:
    """One-shot :class:`OptionRecorder` of every option run that ends in ``batch`` (beside a policy that
    does not record)."""
    return OptionRecorder(planner, episode_ends_only=False)(batch)
