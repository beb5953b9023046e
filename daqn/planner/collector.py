"""PlannerCollector: TorchRL's ``Collector`` running DAQN's two levels, the L1 learner in this process.

It is a stock :class:`torchrl.collectors.Collector` over ``Sequence(PlannerPolicy(planner),
policy)``: the planner policy hands the planner each option run at the step after it ended, and
the ``postproc`` (:class:`~daqn.planner.module.OptionRecorder`) those of each batch that ended
with their episode. Everything else is TorchRL's: iteration,
``frames_per_batch`` / ``total_frames``, single and batched envs, ``shutdown``. The env must
carry the planner's option keys (``make_env`` and ``make_atari_env`` install an
:class:`~daqn.abstraction.option_keys.OptionKeysTransform`); its ``OptionSignalTransform`` caps
the option length.

A convenience, not a requirement: the same loop by hand is ``Collector(env, agent.policy)`` and
``agent.recorder(batch)`` on each batch (examples/stock_collector.py). The planner policy hands
the planner each option run at the step after it ended (the paper's Algorithm 1); the recorder,
those that end with their episode, when their batch arrives.

Example:
    >>> collector = PlannerCollector(env, l0_policy, planner, frames_per_batch=64, total_frames=640)
    >>> for batch in collector:        # [T] (single env) or [B, T] (batched env)
    ...     agent.observe(batch)
    >>> collector.shutdown()
"""
from __future__ import annotations

import warnings

from torchrl.collectors import Collector

from daqn.planner.module import OptionRecorder, PlannerPolicy, RunCounts, Sequence
from daqn.planner.planner import RMaxPlanner

__all__ = ["PlannerCollector"]


class PlannerCollector(Collector, RunCounts):
    """``Collector(env, Sequence(PlannerPolicy(planner, evaluate), policy))`` recording each batch's options.

    Args:
        env: TorchRL env (batch ``[]`` or ``[B]``) writing ``abstract``, ``predicates``, the option
            signal and the option keys.
        policy: the L0 policy (a TensorDict module or callable) reading ``observation``,
            ``head`` (the Q-head index), ``epsilon`` and writing ``action``.
        planner: the L1 agent (:class:`RMaxPlanner`), which chooses and learns.
        frames_per_batch, total_frames: as for ``Collector`` (``total_frames=-1``: no end).
        evaluate: plan without optimism over known options (evaluation runs).
        planner_policy: the :class:`PlannerPolicy` to run (an agent's own); default a new one.
        **kwargs: passed to ``Collector``.

    The runs' counts are here: ``option_runs``, ``option_successes``, ``episodes`` and
    ``option_failures`` ((start state index, option, "terminated" / "timeout" / "other") -> count).
    """

    def __init__(self, env, policy, planner: RMaxPlanner, frames_per_batch: int, total_frames: int = -1,
                 evaluate: bool = False, planner_policy: PlannerPolicy | None = None, **kwargs):
        if total_frames < -1:
            raise ValueError(f"PlannerCollector: total_frames must be -1 (no limit) or >= 0, got {total_frames}")
        if planner_policy is not None and (planner_policy.planner is not planner or planner_policy.evaluate != evaluate):
            raise ValueError("PlannerCollector: planner_policy must hold this planner and the same evaluate flag")
        self.planner = planner
        self.planner_policy = PlannerPolicy(planner, evaluate=evaluate) if planner_policy is None else planner_policy
        self.runs = self.planner_policy.runs
        self.recorder = OptionRecorder(planner, runs=self.runs)  # the runs that end with an episode
        # use_buffers=False: no policy call at construction to learn its output keys (it would
        # have the planner choose on a throw-away copy); the modules declare their out_keys
        kwargs.setdefault("use_buffers", False)
        kwargs.setdefault("auto_register_policy_transforms", False)  # options need no InitTracker
        kwargs.setdefault("trust_policy", True)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*total_frames.*frames_per_batch.*")
            super().__init__(env, Sequence(self.planner_policy, policy), frames_per_batch=frames_per_batch,
                             total_frames=total_frames, postproc=self._record, **kwargs)

    def _record(self, batch):
        self.recorder(batch)
        return batch
