"""The L1 planner as TorchRL pieces: a policy module that starts options, a batch-side recorder.

With the env's :class:`~daqn.abstraction.option_keys.OptionKeysTransform` (``make_env``
installs it) carrying the option keys from step to step and counting ``option_steps`` /
``option_return``, a stock TorchRL collector runs DAQN:

* :class:`PlannerPolicy` goes before the L0 policy. Where a new option must start (after a reset,
  ``option_id == NO_OPTION``; after an option end, ``option_done`` / ``option_truncated`` carried
  to the root by ``step_mdp``; or ``is_init`` when an ``InitTracker`` is there) it calls
  ``planner.choose`` and writes the option keys; elsewhere the running option's keys stay.
  It never calls ``planner.record``.
* :class:`OptionRecorder` (or :func:`record_finished_options`) runs in the main process on each
  collected batch: it finds, in time order, the steps whose ``("next", ...)`` ended an option
  and hands the planner <start, option, summed env reward, F(s_term), terminal>.

Recording from batches keeps one L1 learner whatever the collector: workers only choose. The
planner sees an option's outcome when its batch arrives, not at the step it ends (up to
``frames_per_batch`` steps later), which ``PlannerCollector`` does step by step.

Example:
    >>> from tensordict.nn import TensorDictSequential
    >>> from torchrl.collectors import Collector
    >>> policy = TensorDictSequential(PlannerPolicy(planner), l0_policy)
    >>> collector = Collector(env, policy, frames_per_batch=64, total_frames=640)
    >>> recorder = OptionRecorder(planner)
    >>> for batch in collector:
    ...     recorder(batch)           # the planner learns in this process

Multi-process collectors (``MultiSyncCollector``) are a follow-up: each worker holds its own
copy of the planner inside its policy, so after the main process records a batch the workers'
planners must be refreshed with ``planner.state_dict()`` (TorchRL's weight sync moves only the
policy's tensors, not the planner's python/numpy model). Until that sync exists, use an
in-process collector (``Collector``, optionally over a ``ParallelEnv``, whose workers only step
the envs and receive the option keys as declared env inputs).
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from daqn.abstraction.option_keys import NO_OPTION, OPTION_KEYS
from daqn.planner.planner import EXPLORE, OptionChoice, RMaxPlanner

__all__ = ["PlannerPolicy", "OptionRecorder", "record_finished_options", "choice_from_row"]

_WRITTEN = OPTION_KEYS  # every option key the env declares is written when an option starts


def _flags(td: TensorDictBase, key, n: int) -> np.ndarray:
    """A bool key as a numpy array [n] (False when absent)."""
    value = td.get(key, None)
    if value is None:
        return np.zeros(n, bool)
    return value.reshape(n, -1).cpu().numpy().any(-1)


class PlannerPolicy(TensorDictModuleBase):
    """Starts the planner's options in a TensorDict of batch ``[]`` or ``[B]`` before L0 acts.

    Args:
        planner: the L1 agent (:class:`RMaxPlanner`); only ``choose`` is called.
        evaluate: plan without optimism over known options (evaluation runs).

    Reads ``abstract``, ``predicates``, ``option_id``, ``option_done``, ``option_truncated``
    (and ``is_init`` when present); writes the option keys of
    :mod:`daqn.abstraction.option_keys` for the envs that start an option (``option_steps`` and
    ``option_return`` at 0). ``choices`` holds the last :class:`OptionChoice` per env.

    Note: a TorchRL ``Collector`` built with buffers calls its policy once at construction, on a
    copy of the reset tensordict, to learn the policy's output keys. That ``choose`` is dropped
    (the copy's keys are not kept; the first real step chooses again), but it has the planner
    observe the reset state and may draw from its RNG when the planner already knows options.
    """

    in_keys = ["abstract", "predicates", "option_id", "option_done", "option_truncated"]
    out_keys = list(_WRITTEN)

    def __init__(self, planner: RMaxPlanner, evaluate: bool = False):
        super().__init__()
        self.planner, self.evaluate = planner, bool(evaluate)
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
        need = episode_start | _flags(tensordict, "option_done", n) | _flags(tensordict, "option_truncated", n)
        if len(self.choices) != n:
            self.choices = [None] * n
        if not need.any():
            return tensordict
        cfg = self.planner.config
        abstract = tensordict.get("abstract").reshape(n, cfg["num_attributes"]).cpu().numpy()
        preds = tensordict.get("predicates").reshape(n, cfg["num_predicates"]).cpu().numpy()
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
            row = {"option": c.head, "option_id": c.option, "option_start": torch.as_tensor(c.start),
                   "option_start_predicates": torch.as_tensor(c.start_predicates),
                   "option_goal": torch.as_tensor(c.goal), "epsilon": c.epsilon, "option_eval": c.evaluation,
                   "option_steps": 0, "option_return": 0.0}
            for key, value in row.items():
                values[key][b] = value
            self.options_started += 1
        tensordict.update({k: v.reshape(shape + v.shape[1:]) for k, v in values.items()})
        return tensordict


def choice_from_row(planner: RMaxPlanner, row: dict) -> OptionChoice:
    """The :class:`OptionChoice` a row of option keys (numpy values of one env step) stands for.

    ``start_index`` is the planner's index of (``option_start``, ``option_start_predicates``),
    added when this planner has not seen that state (a worker's planner copy chose there).
    """
    start = np.asarray(row["option_start"], np.int64).reshape(-1)
    preds = np.asarray(row["option_start_predicates"], bool).reshape(-1)
    index = planner.observe_state(start, preds)
    return OptionChoice(option=int(row["option_id"]), head=int(row["option"]), start_index=index, start=start,
                        start_predicates=preds, goal=np.asarray(row["option_goal"], np.int64).reshape(-1),
                        epsilon=float(row["epsilon"]), evaluation=bool(row["option_eval"]))


class OptionRecorder:
    """Hands the planner the option runs that end in collected batches (the main process's L1 learner).

    Call it on each batch (``[T]`` or ``[B, T]``) in collection order. For every step, in time
    order (env by env within a step), whose ``("next", option_done | option_truncated | done)``
    is set and whose option is a planner option (``option_id != NO_OPTION``), it calls
    ``planner.record(choice, reward=("next", "option_return"), end_abstract=("next", "abstract"),
    end_predicates=("next", "predicates"), terminal=("next", "terminated"))``, the choice rebuilt
    from the step's option keys (:func:`choice_from_row`).

    Attributes: ``option_runs``, ``option_successes``, ``episodes`` and ``option_failures``
    ((start state index, option, "terminated" / "timeout" / "other") -> count, as in
    ``PlannerCollector``; "timeout" = ended by ``option_truncated``).
    """

    def __init__(self, planner: RMaxPlanner):
        self.planner = planner
        self.option_runs = 0
        self.option_successes = 0
        self.episodes = 0
        self.option_failures: Counter = Counter()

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
        ended = flag(nxt, "option_done") | truncated_option | done
        ended &= batch.get("option_id").reshape(B, T).cpu().numpy() != NO_OPTION
        self.episodes += int(done.sum())
        if not ended.any():
            return []
        cols = {k: batch.get(k).reshape(B, T).cpu().numpy() for k in ("option", "option_id", "epsilon", "option_eval")}
        n, m = self.planner.config["num_attributes"], self.planner.config["num_predicates"]
        for key, size in (("option_start", n), ("option_start_predicates", m), ("option_goal", n)):
            cols[key] = batch.get(key).reshape(B, T, size).cpu().numpy()
        end_abs = nxt.get("abstract").reshape(B, T, n).cpu().numpy()
        end_pred = nxt.get("predicates").reshape(B, T, m).cpu().numpy()
        ret = nxt.get("option_return").reshape(B, T).cpu().numpy()
        infos = []
        for t in range(T):
            for b in np.flatnonzero(ended[:, t]):
                choice = choice_from_row(self.planner, {k: v[b, t] for k, v in cols.items()})
                info = self.planner.record(choice, float(ret[b, t]), end_abs[b, t], end_pred[b, t],
                                           bool(terminated[b, t]))
                self.option_runs += 1
                self.option_successes += int(info["success"])
                if not info["success"] and choice.option != EXPLORE:
                    how = "terminated" if terminated[b, t] else "timeout" if truncated_option[b, t] else "other"
                    self.option_failures[(choice.start_index, choice.option, how)] += 1
                infos.append(info)
        return infos


def record_finished_options(planner: RMaxPlanner, batch: TensorDictBase) -> list[dict]:
    """One-shot :class:`OptionRecorder`: record the option runs that end in ``batch``."""
    return OptionRecorder(planner)(batch)
