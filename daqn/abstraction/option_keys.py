"""OptionKeysTransform: the planner's option keys as env state, carried and counted by the env.

Why: a stock TorchRL collector (``Collector``, ``MultiSyncCollector``) only carries keys the env
declares, and a ``ParallelEnv`` only ships declared *input* keys to its workers. This transform
declares the keys an L1 planner writes before L0 acts (in the state spec and the observation
spec, as ``TensorDictPrimer`` does), fills them with defaults at reset, and on every step writes
their ``("next", ...)`` values, which ``step_mdp`` carries to the next root:

=========================== ======================= ============================================
key                         default at reset        ``("next", key)`` while an option runs
=========================== ======================= ============================================
``head``                    0 (explore head)        carried (the L0 Q-head index)
``option_id``               ``NO_OPTION`` (-2)      carried (planner option id, EXPLORE = -1)
``option_start``            the reset ``abstract``  carried (int64 ``[N]``)
``option_start_predicates`` the reset predicates    carried (bool ``[M]``)
``option_goal``             all -1                  carried (int64 ``[N]``)
``epsilon``                 1.0                     carried (float32)
``option_eval``             False                   carried
``option_steps``            0                       root + 1 (steps taken, this one included)
``option_return``           0.0                     root + env reward (float64, summed over the
                                                    option, this step included)
=========================== ======================= ============================================

Declared as state, the keys a collector writes at the root now reach ``ParallelEnv`` workers
(whose ``OptionSignalTransform`` otherwise saw no planner keys at all: no option reward, no cap).

So the ``OptionSignalTransform`` step cap (``option_steps + 1 >= step_cap`` truncates) ends
options in any collector: the step count lives in the env, not in a collector.

``option_id == NO_OPTION`` means "no planner option is running" (a random ``env.rollout``, the
baselines' collector, or ``PlannerCollector``, which writes its own root keys each step but not
``option_id``). Then every step is a fresh explore option from the current abstract state, as
``OptionSignalTransform`` treats absent planner keys: ``option_start`` / ``option_start_predicates``
follow ``abstract`` / ``predicates`` and ``option_steps`` / ``option_return`` stay 0 (the other
keys are carried). A planner module (:class:`daqn.planner.module.PlannerPolicy`) writes an
``option_id`` >= -1 when it starts an option, and restarts ``option_steps`` / ``option_return``
at 0.

Example:
    >>> from daqn.envs.factory import make_env
    >>> env = make_env("four_rooms", step_cap=20)  # holds this transform
    >>> td = env.reset()
    >>> int(td["option_id"]), int(td["option_steps"])
    (-2, 0)
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import Transform

from daqn.fast_paths import fast_set

__all__ = ["NO_OPTION", "OPTION_KEYS", "OptionKeysTransform"]

#: ``option_id`` when no planner option runs (the planner's explore runs are EXPLORE = -1)
NO_OPTION = -2
#: the keys this transform declares
OPTION_KEYS = ("head", "option_id", "option_start", "option_start_predicates", "option_goal", "epsilon",
               "option_eval", "option_steps", "option_return")


class OptionKeysTransform(Transform):
    """Declares, resets, carries and counts the planner's option keys (see the module docstring).

    Append it after the ``AbstractStateTransform`` (it reads ``abstract`` / ``predicates``, and
    ``reward`` of the step); ``make_env`` puts it after the ``OptionSignalTransform``, which reads
    the root values before this transform writes the next ones.

    Args:
        num_attributes: N, the length of ``abstract``.
        num_predicates: M, the length of ``predicates``.
        abstract_key, predicates_key, reward_key (NestedKey, optional): where the abstract state,
            its predicates and the env reward are read. Default to ``"abstract"``,
            ``"predicates"``, ``"reward"``.
    """

    def __init__(self, num_attributes: int, num_predicates: int, abstract_key="abstract",
                 predicates_key="predicates", reward_key="reward"):
        if int(num_attributes) < 1 or int(num_predicates) < 0:
            raise ValueError(f"OptionKeysTransform: need num_attributes >= 1 and num_predicates >= 0, "
                             f"got {num_attributes}, {num_predicates}")
        super().__init__(in_keys=[], out_keys=[])
        self.num_attributes, self.num_predicates = int(num_attributes), int(num_predicates)
        self.abstract_key, self.predicates_key, self.reward_key = abstract_key, predicates_key, reward_key

    # ------------------------------------------------------------------ specs
    def _specs(self, batch: torch.Size, device) -> dict:
        n, m = (self.num_attributes,), (self.num_predicates,)
        return {
            "head": Unbounded(batch, dtype=torch.int64, device=device),
            "option_id": Unbounded(batch, dtype=torch.int64, device=device),
            "option_start": Unbounded(batch + n, dtype=torch.int64, device=device),
            "option_start_predicates": Binary(n=self.num_predicates, shape=batch + m, dtype=torch.bool,
                                              device=device),
            "option_goal": Unbounded(batch + n, dtype=torch.int64, device=device),
            "epsilon": Unbounded(batch, dtype=torch.float32, device=device),
            "option_eval": Unbounded(batch, dtype=torch.bool, device=device),
            "option_steps": Unbounded(batch, dtype=torch.int64, device=device),
            "option_return": Unbounded(batch, dtype=torch.float64, device=device),
        }

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key, spec in self._specs(observation_spec.shape, observation_spec.device).items():
            observation_spec[key] = spec
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        # state keys: a ParallelEnv ships them to its workers, step_mdp and collectors carry them
        state = input_spec["full_state_spec"]
        if state is None:
            state = Composite(shape=input_spec.shape, device=input_spec.device)
        for key, spec in self._specs(state.shape, state.device).items():
            state[key] = spec
        input_spec["full_state_spec"] = state
        return input_spec

    # ---------------------------------------------------------------- running
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # a partial reset of a batched env is merged by TorchRL (reset rows only)
        shape, dev = tensordict_reset.batch_size, tensordict_reset.device
        abstract = tensordict_reset.get(self.abstract_key, None)
        preds = tensordict_reset.get(self.predicates_key, None)
        if abstract is None or preds is None:
            raise KeyError(f"OptionKeysTransform: {self.abstract_key!r} / {self.predicates_key!r} missing "
                           f"from the reset output; append an AbstractStateTransform before it")
        tensordict_reset.update({
            "head": torch.zeros(shape, dtype=torch.int64, device=dev),
            "option_id": torch.full(shape, NO_OPTION, dtype=torch.int64, device=dev),
            "option_start": abstract.clone(),
            "option_start_predicates": preds.clone(),
            "option_goal": torch.full_like(abstract, -1),
            "epsilon": torch.ones(shape, dtype=torch.float32, device=dev),
            "option_eval": torch.zeros(shape, dtype=torch.bool, device=dev),
            "option_steps": torch.zeros(shape, dtype=torch.int64, device=dev),
            "option_return": torch.zeros(shape, dtype=torch.float64, device=dev),
        })
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        abstract = next_tensordict.get(self.abstract_key, None)
        preds = next_tensordict.get(self.predicates_key, None)
        if abstract is None or preds is None:
            raise KeyError(f"OptionKeysTransform: {self.abstract_key!r} / {self.predicates_key!r} missing "
                           f"from the step output; append an AbstractStateTransform before it")
        root = {k: tensordict.get(k, None) for k in OPTION_KEYS}
        if any(v is None for v in root.values()):  # a hand-made input without the keys: reset defaults
            defaults = self._reset(None, next_tensordict.select(self.abstract_key, self.predicates_key))
            root = {k: defaults.get(k) if v is None else v for k, v in root.items()}
        steps, ret, start, start_preds = (root[k] for k in ("option_steps", "option_return", "option_start",
                                                             "option_start_predicates"))
        reward = next_tensordict.get(self.reward_key)
        values = (root["option_id"], steps, ret, reward, start, start_preds, abstract, preds)
        # one rule for numpy views on CPU (a few microseconds) and torch tensors elsewhere
        on_cpu = all(t.is_cpu for t in values)
        xp = np if on_cpu else torch
        option_id, steps, ret, reward, start, start_preds, abstract, preds = (
            v.numpy() if on_cpu else v for v in values)
        active = option_id != NO_OPTION
        new_steps = xp.where(active, steps + 1, 0)
        new_ret = xp.where(active, ret + reward.reshape(ret.shape), 0.0)
        start = xp.where(active[..., None], start, abstract)
        start_preds = xp.where(active[..., None], start_preds, preds)
        if on_cpu:
            new_steps, new_ret = np.asarray(new_steps, np.int64), np.asarray(new_ret, np.float64)
            new_steps, new_ret, start, start_preds = (torch.from_numpy(np.asarray(x))
                                                      for x in (new_steps, new_ret, start, start_preds))
        root.update(option_start=start, option_start_predicates=start_preds, option_steps=new_steps,
                    option_return=new_ret)
        for key, value in root.items():  # shapes and devices are right by construction
            fast_set(next_tensordict, key, value)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline use on a transition tensordict with a ``"next"`` entry."""
        self._step(tensordict, tensordict.get("next"))
        return tensordict
