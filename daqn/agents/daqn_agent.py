"""DAQNAgent: the L1 planner steering the L0 skills, assembled from config.

The agent is the L1 side, the :class:`~daqn.planner.RMaxPlanner` and the evaluation that reads it
without changing it, over an L0 side (``agent.skills``, daqn/agents/skills.py): the multi-head
Q-network with its replay and learner, or the oracle for ``agent.l0=oracle``, behind one
interface. Evaluation runs the same planner greedily over known options, L0 at epsilon 0.01.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from daqn.agents.common import StepHook, mean_eval_return
from daqn.agents.skills import LearnedSkills, OracleSkills
from daqn.agents.strategies import L0Strategies
from daqn.config import PlannerConfig
from daqn.errors import ConfigError
from daqn.planner.collector import PlannerCollector
from daqn.planner.module import OptionRecorder, PlannerPolicy, Sequence
from daqn.planner.planner import RMaxPlanner
from daqn.planner.strategies import PlannerStrategies

__all__ = ["DAQNAgent", "make_planner", "joint_group", "L0_KINDS"]

L0_KINDS = ("dqn", "oracle")
#: frames per evaluation batch: the planner records an evaluation's options from its batches
EVAL_BATCH = 32


class DAQNAgent:
    """L1 R-Max planner + L0 multi-head DQN (or oracle skills), driven by ``daqn.train``.

    The TorchRL pieces: ``policy`` (the planner's :class:`PlannerPolicy`, the head allocator and the
    multi-head Q-network with its per-option epsilon) for a stock ``Collector``, with ``recorder``
    (an :class:`~daqn.planner.module.OptionRecorder`) on its batches; ``l0_policy``, the same without
    the planner; ``replay`` (a ``torchrl.data.TensorDictReplayBuffer``); ``loss`` (a ``LossModule``).
    ``make_collector`` builds that collector (:class:`PlannerCollector`), as ``daqn-train`` runs it.
    """

    def __init__(self, env, device, seed: int, name: str = "daqn", l0: str = "dqn", planner=None,
                 network=None, replay=None, optim=None, learner=None,
                 relabel_fraction: float = 0.0, success_fraction: float = 0.0, acting: str = "epsilon_greedy",
                 _target_: str | None = None):
        if l0 not in L0_KINDS:
            raise ValueError(f"agent.l0={l0!r} is unknown; choose one of {', '.join(L0_KINDS)}")
        l0_strategies = L0Strategies.named(acting, network.head_init)  # refuses an unknown name
        self.name, self.l0, self.device = name, l0, torch.device(device)
        spec = env.abstraction
        self.spec = spec
        self.planner = make_planner(spec, planner, network.head_capacity, seed, getattr(env, "projection", None))
        self._epsilons: list[float] = []
        # the L0 side: the skills that carry the options out (daqn/agents/skills.py)
        if l0 == "oracle":  # it plans on its own env's simulator: in-process envs only
            self.skills = OracleSkills(env, seed)
        else:
            self.skills = LearnedSkills(env, self.planner, self.device, seed, network, replay, optim, learner,
                                        planner.min_epsilon, relabel_fraction, success_fraction, l0_strategies)
        self.l0_policy = self.skills.policy
        self.planner_policy = PlannerPolicy(self.planner)
        self.policy = Sequence(self.planner_policy, self.l0_policy)
        #: beside ``policy`` in a stock loop: the option runs that end with an episode
        self.recorder = OptionRecorder(self.planner, runs=self.planner_policy.runs)

    # the L0 side's pieces, as the loop and the tools reach them
    @property
    def replay(self):
        """The option-tagged ``torchrl.data.TensorDictReplayBuffer``; None for the oracle."""
        return self.skills.replay

    @property
    def learner(self):
        return self.skills.learner

    @property
    def qnet(self):
        return self.skills.qnet

    @property
    def heads(self):
        return self.skills.heads

    @property
    def relabel(self):
        return self.skills.relabel

    @property
    def success(self):
        return self.skills.success

    @property
    def loss(self):
        """The L0 ``torchrl.objectives.LossModule`` (Double DQN + MMC over all heads); None for the oracle."""
        return self.skills.loss

    # -- the loop's interface ---------------------------------------------------------------
    def make_collector(self, env, frames_per_batch: int, total_frames: int) -> PlannerCollector:
        """A stock ``Collector`` over ``policy`` recording the finished options into the planner
        (``total_frames``: -1 no end, 0 nothing)."""
        self.collector = PlannerCollector(env, self.l0_policy, self.planner, frames_per_batch=frames_per_batch,
                                          total_frames=total_frames, planner_policy=self.planner_policy)
        return self.collector

    def worker_policy(self, sync):
        """The policy for a multi-process collector's workers (``MultiSyncCollector``): a copy of the
        planner that chooses without learning, reloaded from ``sync``
        (:class:`~daqn.planner.sync.PlannerSync`, which the learner's process publishes to after
        recording each batch with ``OptionRecorder(agent.planner, episode_ends_only=False)``), then
        the L0 policy; TorchRL's ``update_policy_weights_()`` moves the Q-network's weights."""
        if not hasattr(self.skills, "worker_policy"):
            raise ValueError("agent.l0=oracle plans on the env it steps: use an in-process collector")
        planner_policy = PlannerPolicy(self.planner, record=False, sync=sync)
        return Sequence(planner_policy, self.skills.worker_policy(self.planner))

    def observe(self, batch: TensorDictBase) -> list[float]:
        """Store the batch and run the L0 updates it is due (none for the oracle)."""
        self._epsilons.append(float(batch.get("epsilon").float().mean()))
        return self.skills.observe(batch)

    def evaluate(self, env, frames: int, epsilon: float = 0.01, on_step=None, report: dict | None = None) -> float:
        """Mean episode reward over ``frames`` frames: greedy planner, known options, L0 at ``epsilon``
        (the learned heads and the oracle alike; 0 is a greedy L0).

        The planner is left exactly as it was (model, explore counts, RNG): evaluation frames are
        not training frames, so nothing seen in them may feed the L1 model, and training does not
        depend on how often it is evaluated. ``on_step(tensordict)`` is called before every
        action (video recording). ``report``, when given, receives the finished episodes'
        ``"returns"``, the evaluation's ``"option_runs"`` and ``"option_successes"``, and
        ``"option_failures"``: the ten (start state, option) pairs that failed most, by how.
        """
        self.skills.set_eval_epsilon(epsilon)
        policy = self.skills.eval_policy_for(env)
        if on_step is not None:
            policy = Sequence(StepHook(on_step), policy)
        before = self.planner.state_dict()  # a snapshot: fresh lists, arrays and dicts
        collector = PlannerCollector(env, policy, self.planner, frames_per_batch=min(frames, EVAL_BATCH),
                                     total_frames=frames, evaluate=True)
        try:
            mean = mean_eval_return(collector, report)
            if report is not None:
                report.update(option_runs=collector.option_runs, option_successes=collector.option_successes,
                              option_failures=self._failure_table(collector.option_failures))
            return mean
        finally:
            collector.shutdown(close_env=False)
            self.planner.load_state_dict(before)

    def _failure_table(self, failures, listed: int = 10) -> list[dict]:
        """The (start state, option) pairs that failed most often, with how their runs ended."""
        by_pair: dict = {}
        for (state, option, how), n in failures.items():
            by_pair.setdefault((state, option), {})[how] = n
        model = self.planner.model
        rows = [{"state": self.spec.describe(model.state_attrs[s]), "option": o,
                 "goal": self.spec.describe_diff(model.option_diff[o]), "failures": sum(ends.values()), **ends}
                for (s, o), ends in by_pair.items()]
        return sorted(rows, key=lambda r: -r["failures"])[:listed]

    def stats(self) -> dict:
        s = self.planner.stats()
        eps = sum(self._epsilons) / len(self._epsilons) if self._epsilons else None
        self._epsilons = []
        return {"l1_states": s["l1_states"], "l1_options": s["l1_options"],
                "option_success_mean": s["option_success_mean"], "epsilon_mean": eps,
                "explore_options_left": s["explore_options_left"], "stranded_runs": s["stranded_runs"],
                "explore_rounds": s["explore_rounds"]}

    def draw_graph(self, path):
        from daqn.planner.graph import draw_graph

        if self.planner.model.num_states == 0:
            return None
        return draw_graph(self.planner, path, describe=self.spec.describe)

    def state_dict(self, replay_max_bytes: int = 0) -> dict:
        return {"planner": self.planner.state_dict(), **self.skills.state_dict(replay_max_bytes)}

    def load_state_dict(self, state: dict) -> None:
        self.planner.load_state_dict(state["planner"])
        self.skills.load_state_dict(state)


def make_planner(spec, planner, head_capacity: int, seed: int, projection=None) -> RMaxPlanner:
    """The L1 planner of an ``agent.planner`` config node for an abstraction ``spec``; the env's
    ``projection`` gives predicted states their predicates (``unseen_states=predicted``)."""
    if planner.unseen_states == "predicted" and projection is None:
        raise ConfigError("agent.planner.unseen_states=predicted needs the env's projection (env.projection), "
                          "which gives a predicted state its predicates; this env has none")
    return RMaxPlanner(
        spec.num_attributes, spec.num_predicates, m=planner.m, n_explore=planner.n_explore,
        rmax=planner.rmax, gamma=planner.gamma, vi_tol=planner.vi_tol,
        eval_fraction=planner.eval_fraction, success_window=planner.success_window,
        min_epsilon=planner.min_epsilon, head_capacity=head_capacity, seed=seed,
        joint_attributes=[joint_group(spec, planner.joint_attributes)], counted_attributes=spec.counters,
        m_weak=planner.m_weak, weak_success=planner.weak_success,
        strategies=PlannerStrategies.named(planner.explore_scope, planner.outcomes, planner.unseen_states,
                                           planner.eval_options, planner.weak_options, planner.option_diffs,
                                           predicates=None if projection is None else projection.predicates),
    )


def joint_group(spec, names) -> list[int]:
    """Indices of ``agent.planner.joint_attributes`` in the abstraction. The default, the paper's
    location ``[room, sector]``, keeps whichever of the two the abstraction has; names of your own
    must all exist (a typo would silently factor the location apart)."""
    names = list(names)
    missing = [n for n in names if n not in spec.attributes]
    if missing and names != PlannerConfig().joint_attributes:
        raise ConfigError(f"agent.planner.joint_attributes names {missing}, which the abstraction does not have; "
                          f"its attributes: {', '.join(spec.attributes)}")
    return [spec.index(n) for n in names if n in spec.attributes]

