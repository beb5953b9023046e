"""The L0 side of DAQN: the skills that carry out the planner's options, behind one interface.

Two kinds, picked by ``agent.l0``: :class:`LearnedSkills` (the paper's L0: one multi-head deep
Q-network, an option-tagged replay and its learner) and :class:`OracleSkills` (perfect skills
that plan on the env's own simulator: the planner's upper bound). Each gives ``policy`` (acts on
the option keys the planner wrote), ``eval_policy_for(env)`` (the same at an evaluation epsilon,
set by ``set_eval_epsilon``), ``observe(batch)`` (store and learn; nothing for the oracle) and
``state_dict`` / ``load_state_dict``. The L1 side, the planner, is the agent's
(:class:`~daqn.agents.daqn_agent.DAQNAgent`).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from daqn.agents.common import DevicePolicy, action_spec, make_learner, make_replay, make_trunk, observation_shape
from daqn.agents.policy import make_policy
from daqn.agents.qnet import make_q_module
from daqn.agents.relabel import RELABEL_KEYS, L1StateTags, OptionRelabeler
from daqn.agents.strategies import FreshHeads, L0Strategies
from daqn.agents.success_replay import SuccessReplay
from daqn.planner.module import Sequence
from daqn.planner.planner import EXPLORE_HEAD, RMaxPlanner, head_of, heads_needed

__all__ = ["HeadAllocator", "EvalEpsilon", "LearnedSkills", "OracleSkills"]


class HeadAllocator(TensorDictModuleBase):
    """Gives every option the planner has discovered its own L0 head before the policy acts.

    With ``learner`` given (training), each option discovered from then on starts its head as
    ``head_init`` says (:class:`~daqn.agents.strategies.SiblingHeads`: a copy of its sibling
    option's trained head, when it has one). Evaluation uses an allocator without: the options it
    finds are undone afterwards.
    """

    in_keys = ["head"]
    out_keys: list = []

    def __init__(self, planner: RMaxPlanner, qnet, learner=None, head_init: FreshHeads | None = None):
        super().__init__()
        self.planner, self.qnet, self.learner = planner, qnet, learner
        self.head_init = head_init if head_init is not None else FreshHeads()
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
                sibling = self.head_init.start_from(model, option, self.planner.joint)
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

    in_keys = ["epsilon", "head"]
    out_keys = ["epsilon"]

    def __init__(self, epsilon: float):
        super().__init__()
        self.epsilon = float(epsilon)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eps = tensordict.get("epsilon")
        explore = tensordict.get("head").reshape(eps.shape) == EXPLORE_HEAD
        tensordict.set("epsilon", torch.where(explore, eps, eps.clamp(max=self.epsilon)))
        return tensordict


class LearnedSkills:
    """The paper's L0: a multi-head Q-network (one head per option), its replay and learner.

    Args:
        env: the training env (observation and action specs, batch size).
        planner: the L1 planner (the head allocator gives each discovered option a head; the
            relabeler and the success replay read its model).
        device, seed: where the networks live; the replay's and relabeler's seed.
        network, replay, optim, learner: the agent's config nodes.
        min_epsilon: evaluation epsilon cap's default (``agent.planner.min_epsilon``).
        relabel_fraction, success_fraction: the recipe's shares of relabelled and successful rows.
        strategies: how L0 acts and how a new option's head starts
            (:class:`~daqn.agents.strategies.L0Strategies`; default: the paper's).
    """

    def __init__(self, env, planner: RMaxPlanner, device, seed: int, network, replay, optim, learner,
                 min_epsilon: float, relabel_fraction: float = 0.0, success_fraction: float = 0.0,
                 strategies: L0Strategies | None = None):
        strategies = strategies if strategies is not None else L0Strategies()
        self.acting = strategies.acting
        self.acting.prepare(env)
        mask_key = self.acting.mask_key
        q = make_q_module(make_trunk(observation_shape(env), network.hidden),
                          int(action_spec(env).space.n), capacity=network.head_capacity).to(device)
        self.qnet = q.module
        greedy = DevicePolicy(make_policy(q, action_spec(env), action_mask_key=mask_key), device,
                              in_keys=["observation", "head", "epsilon", *([mask_key] if mask_key else [])],
                              out_keys=["action"])
        self.eval_epsilon = EvalEpsilon(min_epsilon)
        self.relabel = None
        if relabel_fraction:  # the relabeler rejects a fraction outside [0, 1]
            self.relabel = OptionRelabeler(lambda: planner.model, lambda: self.qnet.num_heads,
                                           relabel_fraction, learner.gamma, seed=seed)
        self.tags_l1_states = bool(relabel_fraction or success_fraction)
        self.replay = make_replay(env, replay, learner, device, seed,
                                  extra_keys=RELABEL_KEYS if self.tags_l1_states else ())
        if self.tags_l1_states:  # every extend stores the planner indices the relabeler reads
            self.replay.append_transform(L1StateTags(lambda: planner.model))
        self.success = None
        if success_fraction:  # rejects a fraction outside [0, 1]
            # the learner samples through it; it relabels the uniformly drawn rows itself
            self.success = SuccessReplay(self.replay, lambda: planner.model, lambda: self.qnet.num_heads,
                                         success_fraction, learner.gamma, seed=seed + 1, then=self.relabel)
        self.learner = make_learner(q, learner, optim, batch_transform=self.relabel if self.success is None else None)
        self.heads = HeadAllocator(planner, self.qnet, self.learner, strategies.head_init)
        self.policy = Sequence(self.heads, greedy)
        # a multi-process collector's workers: heads for their planner copy's options, no learner
        self.worker_policy = lambda worker_planner: Sequence(HeadAllocator(worker_planner, self.qnet), greedy)
        eval_heads = HeadAllocator(planner, self.qnet)

        def eval_policy_for(eval_env):
            self.acting.prepare(eval_env)
            return Sequence(eval_heads, self.eval_epsilon, greedy)

        self.eval_policy_for = eval_policy_for

    @property
    def loss(self):
        """The ``torchrl.objectives.LossModule`` (Double DQN + MMC over all heads)."""
        return self.learner.loss_module

    def set_eval_epsilon(self, epsilon: float) -> None:
        self.eval_epsilon.epsilon = epsilon

    def observe(self, batch: TensorDictBase) -> list[float]:
        """Store the batch and run the L0 updates it is due. The heads of options discovered from
        it are set up first: under a multi-process collector the policy that does it runs elsewhere."""
        self.heads(batch)
        self.replay.extend(batch)
        out = self.learner.step(self.replay if self.success is None else self.success, batch.numel())
        return [out["loss"]] if out else []

    def state_dict(self, replay_max_bytes: int = 0) -> dict:
        state = {"learner": self.learner.state_dict()}
        if self.replay.nbytes() <= replay_max_bytes:
            state["replay"] = self.replay.state_dict()
        if self.relabel is not None:
            state["relabel_rng"] = self.relabel.rng.bit_generator.state
        if self.success is not None:
            state["success_replay"] = self.success.state_dict()
        state["head_copies"] = dict(self.heads.copied)
        return state

    def load_state_dict(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
        if self.relabel is not None and "relabel_rng" in state:
            self.relabel.rng.bit_generator.state = state["relabel_rng"]
        if self.success is not None and "success_replay" in state:
            self.success.load_state_dict(state["success_replay"])
        self.heads.copied = dict(state.get("head_copies", {}))  # older checkpoints: none kept


class OracleSkills:
    """Perfect skills (``agent.l0=oracle``, grid worlds): each option planned on the env's own
    simulator; nothing to learn or store. The planner's upper bound on what a learned L0 allows."""

    qnet = replay = learner = heads = relabel = success = loss = acting = None
    tags_l1_states = False

    def __init__(self, env, seed: int):
        from daqn.planner.oracle import OracleL0

        num_actions = int(action_spec(env).space.n)
        self.policy = OracleL0(env, num_actions=num_actions, seed=seed)
        self._epsilon = 0.0

        def eval_policy_for(eval_env):
            policy = OracleL0(eval_env, num_actions=num_actions, seed=seed + 1)
            policy.epsilon = self._epsilon
            return policy

        self.eval_policy_for = eval_policy_for

    def set_eval_epsilon(self, epsilon: float) -> None:
        self._epsilon = epsilon

    def observe(self, batch: TensorDictBase) -> list[float]:
        return []

    def state_dict(self, replay_max_bytes: int = 0) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass
