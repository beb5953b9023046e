"""DAQNAgent: the L1 planner steering the multi-head L0 network, assembled from config.

It owns the pieces the training loop drives: the :class:`~daqn.planner.RMaxPlanner`, the L0
policy (multi-head Q network, or the oracle for ``agent.l0=oracle``), the option-tagged replay
and the learner. Evaluation runs the same planner greedily over known options, L0 at epsilon 0.01.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from daqn.agents.common import (
    DevicePolicy, StepHook, action_spec, make_learner, make_replay, make_trunk, mean_eval_return,
    observation_shape,
)
from daqn.agents.head_init import HEAD_INITS, sibling_option
from daqn.agents.policy import make_policy
from daqn.agents.qnet import make_q_module
from daqn.agents.relabel import RELABEL_KEYS, L1StateTags, OptionRelabeler
from daqn.agents.success_replay import SuccessReplay
from daqn.config import PlannerConfig
from daqn.errors import ConfigError
from daqn.planner.collector import PlannerCollector
from daqn.planner.module import PlannerPolicy
from daqn.planner.planner import EXPLORE_HEAD, RMaxPlanner, head_of, heads_needed

L0_KINDS = ("dqn", "oracle")


class HeadAllocator(TensorDictModuleBase):
    """Gives every option the planner has discovered its own L0 head before the policy acts.

    With ``learner`` given (training), each option discovered from then on starts its head as a
    copy of its sibling option's head (:func:`~daqn.agents.head_init.sibling_option`) when it
    has one. Evaluation uses an allocator without: the options it finds are undone afterwards.
    """

    in_keys = ["option"]
    out_keys: list = []

    def __init__(self, planner: RMaxPlanner, qnet, learner=None):
        super().__init__()
        self.planner, self.qnet, self.learner = planner, qnet, learner
        self._next_option = None  # first option whose head is still to be set up
        self.copied: dict[int, int] = {}  # option -> sibling whose head it started from

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        model = self.planner.model
        needed = heads_needed(model.num_options)
        if needed > self.qnet.num_heads:
            self.qnet.ensure_heads(needed)
        if self.learner is not None:
            if self._next_option is None:  # a fresh run, or options restored with their heads
                self._next_option = model.num_options
            for option in range(self._next_option, model.num_options):
                sibling = sibling_option(model, option, self.planner.joint)
                if sibling is not None:
                    self.learner.copy_head(head_of(sibling), head_of(option))
                    self.copied[option] = sibling
            self._next_option = max(self._next_option, model.num_options)
        return tensordict


class EvalEpsilon(TensorDictModuleBase):
    """Caps the planner's per-option epsilon during evaluation (the paper evaluates at 0.01).

    Explore runs (head 0, where evaluation falls back when a state has no known option) stay
    random, as in training and under the oracle L0: head 0 is never rewarded, so acting on it
    greedily would only walk into a wall.
    """

    in_keys = ["epsilon", "option"]
    out_keys = ["epsilon"]

    def __init__(self, epsilon: float):
        super().__init__()
        self.epsilon = float(epsilon)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eps = tensordict.get("epsilon")
        explore = tensordict.get("option").reshape(eps.shape) == EXPLORE_HEAD
        tensordict.set("epsilon", torch.where(explore, eps, eps.clamp(max=self.epsilon)))
        return tensordict


class DAQNAgent:
    """L1 R-Max planner + L0 multi-head DQN (or oracle skills), driven by ``daqn.train``.

    The TorchRL pieces: ``policy`` (the planner's :class:`PlannerPolicy`, the head allocator and the
    multi-head Q-network with its per-option epsilon) for a stock ``Collector``; ``l0_policy``, the
    same without the planner, for :class:`PlannerCollector`, which runs the planner itself;
    ``replay`` (a ``torchrl.data.TensorDictReplayBuffer``); ``loss`` (a ``LossModule``).
    """

    def __init__(self, env, device, seed: int, name: str = "daqn", l0: str = "dqn", planner=None,
                 network=None, replay=None, optim=None, learner=None, step_cap: int | None = None,
                 relabel_fraction: float = 0.0, success_fraction: float = 0.0, _target_: str | None = None):
        if l0 not in L0_KINDS:
            raise ValueError(f"agent.l0={l0!r} is unknown; choose one of {', '.join(L0_KINDS)}")
        if network.head_init not in HEAD_INITS:
            raise ConfigError(f"agent.network.head_init={network.head_init!r} is unknown; "
                             f"choose one of {', '.join(HEAD_INITS)}")
        self.name, self.l0, self.device = name, l0, torch.device(device)
        spec = env.abstraction
        self.spec = spec
        self.step_cap = int(step_cap if step_cap is not None else getattr(_option_signal(env), "step_cap", 500))
        self.planner = RMaxPlanner(
            spec.num_attributes, spec.num_predicates, m=planner.m, n_explore=planner.n_explore,
            rmax=planner.rmax, gamma=planner.gamma, vi_tol=planner.vi_tol,
            eval_fraction=planner.eval_fraction, success_window=planner.success_window,
            min_epsilon=planner.min_epsilon, head_capacity=network.head_capacity, seed=seed,
            joint_attributes=[joint_group(spec, planner.joint_attributes)],
            m_weak=planner.m_weak, weak_success=planner.weak_success, explore_scope=planner.explore_scope,
        )
        self.replay = self.learner = None
        self._epsilons: list[float] = []
        if l0 == "oracle":
            from daqn.planner.oracle import OracleL0

            self.l0_policy = OracleL0(env, num_actions=int(action_spec(env).space.n), seed=seed)
            self.policy = self.l0_policy  # it plans on its own env's simulator: PlannerCollector only
            self.eval_policy_for = lambda eval_env: OracleL0(eval_env, num_actions=int(action_spec(env).space.n),
                                                             seed=seed + 1)
            return
        q = make_q_module(make_trunk(observation_shape(env), network.hidden),
                          int(action_spec(env).space.n), capacity=network.head_capacity).to(self.device)
        self.qnet = q.module
        greedy = DevicePolicy(make_policy(q, action_spec(env)), self.device,
                              in_keys=["observation", "option", "epsilon"], out_keys=["action"])
        self._eval_epsilon = EvalEpsilon(planner.min_epsilon)
        self.relabel = None
        if relabel_fraction:  # the relabeler rejects a fraction outside [0, 1]
            self.relabel = OptionRelabeler(lambda: self.planner.model, lambda: self.qnet.num_heads,
                                           relabel_fraction, learner.gamma, seed=seed)
        self.tags_l1_states = bool(relabel_fraction or success_fraction)
        self.replay = make_replay(env, replay, learner, self.device, seed,
                                  extra_keys=RELABEL_KEYS if self.tags_l1_states else ())
        if self.tags_l1_states:  # every extend stores the planner indices the relabeler reads
            self.replay.append_transform(L1StateTags(lambda: self.planner.model))
        self.success = None
        if success_fraction:  # rejects a fraction outside [0, 1]
            # the learner samples through it; it relabels the uniformly drawn rows itself
            self.success = SuccessReplay(self.replay, lambda: self.planner.model, lambda: self.qnet.num_heads,
                                         success_fraction, learner.gamma, seed=seed + 1, then=self.relabel)
        self.learner = make_learner(q, learner, optim, batch_transform=self.relabel if self.success is None else None)
        self.heads = HeadAllocator(self.planner, self.qnet, self.learner if network.head_init == "sibling" else None)
        self.l0_policy = _Sequence(self.heads, greedy)
        self.policy = _Sequence(PlannerPolicy(self.planner), self.l0_policy)
        eval_heads = HeadAllocator(self.planner, self.qnet)
        self.eval_policy_for = lambda eval_env: _Sequence(eval_heads, self._eval_epsilon, greedy)

    @property
    def loss(self):
        """The L0 ``torchrl.objectives.LossModule`` (Double DQN + MMC over all heads); None for the oracle."""
        return None if self.learner is None else self.learner.loss_module

    # -- the loop's interface ---------------------------------------------------------------
    def make_collector(self, env, frames_per_batch: int, total_frames: int) -> PlannerCollector:
        self.collector = PlannerCollector(env, self.l0_policy, self.planner, frames_per_batch=frames_per_batch,
                                          total_frames=total_frames, step_cap=self.step_cap)
        return self.collector

    def observe(self, batch: TensorDictBase) -> list[float]:
        """Store the batch and run the L0 updates it is due (none for the oracle)."""
        self._epsilons.append(float(batch.get("epsilon").float().mean()))
        if self.learner is None:
            return []
        self.replay.extend(batch)
        out = self.learner.step(self.replay if self.success is None else self.success, batch.numel())
        return [out["loss"]] if out else []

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
        policy = self.eval_policy_for(env)
        if self.learner is not None:
            self._eval_epsilon.epsilon = epsilon
        else:
            policy.epsilon = epsilon
        if on_step is not None:
            policy = _Sequence(StepHook(on_step), policy)
        collector = PlannerCollector(env, policy, self.planner,
                                     frames_per_batch=min(frames, 500), total_frames=frames,
                                     step_cap=self.step_cap, evaluate=True)
        before = self.planner.state_dict()  # a snapshot: fresh lists, arrays and dicts
        try:
            mean = mean_eval_return(collector, report)
            if report is not None:
                report.update(option_runs=collector.option_runs, option_successes=collector.option_successes,
                              option_failures=self._failure_table(collector.option_failures))
            return mean
        finally:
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
        state = {"planner": self.planner.state_dict()}
        if self.learner is not None:
            state["learner"] = self.learner.state_dict()
            if self.replay.nbytes() <= replay_max_bytes:
                state["replay"] = self.replay.state_dict()
            if self.relabel is not None:
                state["relabel_rng"] = self.relabel.rng.bit_generator.state
            if self.success is not None:
                state["success_replay"] = self.success.state_dict()
            state["head_copies"] = dict(self.heads.copied)
        return state

    def load_state_dict(self, state: dict) -> None:
        self.planner.load_state_dict(state["planner"])
        if self.learner is not None:
            self.learner.load_state_dict(state["learner"])
            if "replay" in state:
                self.replay.load_state_dict(state["replay"])
            if self.relabel is not None and "relabel_rng" in state:
                self.relabel.rng.bit_generator.state = state["relabel_rng"]
            if self.success is not None and "success_replay" in state:
                self.success.load_state_dict(state["success_replay"])
            self.heads.copied = dict(state.get("head_copies", {}))  # older checkpoints: none kept


class _Sequence(TensorDictModuleBase):
    """Calls modules in order (a TensorDictSequential without key bookkeeping)."""

    def __init__(self, *modules):
        super().__init__()
        self.modules_ = torch.nn.ModuleList(modules)
        self.in_keys = sorted({k for m in modules for k in m.in_keys}, key=str)
        self.out_keys = sorted({k for m in modules for k in m.out_keys}, key=str)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for module in self.modules_:
            tensordict = module(tensordict)
        return tensordict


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


def _option_signal(env):
    """The env's OptionSignalTransform (for its step cap), or None (batched envs are not probed:
    a ParallelEnv would forward the attribute lookup to its workers)."""
    from torchrl.envs import TransformedEnv

    from daqn.abstraction.option_signal import OptionSignalTransform

    if not isinstance(env, TransformedEnv):
        return None
    transform = env.transform
    for t in (transform if transform is not None and hasattr(transform, "__iter__") else [transform]):
        if isinstance(t, OptionSignalTransform):
            return t
    return None
