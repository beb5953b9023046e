"""Intra-option relabelling: replay one option's transitions for another option of the same state.

Why: an option runs from abstract state z until the abstract state changes, so every option that
applies at z ends on the same transition of a run started at z; only the reward differs (1 when
the new abstract state is that option's goal). A transition collected under one option (or an
explore run at epsilon 1) is therefore a valid off-policy sample for every option applicable at
z, with its reward recomputed (1 when F(s') is that option's goal) and its Monte-Carlo return
(``gamma ** steps_left`` when the run ended in that goal, else 0). The paper trains each head on its own runs only (``fraction=0``); relabelling a share of each batch
gives rarely run options data from the explore runs and travel through their state.

The replay must store ``l1_state`` and ``("next", "l1_state")`` (planner indices of F(s) and
F(s'), written by :func:`tag_l1_states`), ``("run_end", "l1_state")`` and ``run_steps_left``
(all four are :data:`RELABEL_KEYS`, see :class:`~daqn.agents.replay.OptionReplayBuffer` ``extra_keys``).

Example:
    >>> relabel = OptionRelabeler(planner, num_heads=lambda: qnet.num_heads, fraction=0.5)  # doctest: +SKIP
    >>> batch = relabel(replay.sample())  # doctest: +SKIP
"""
from __future__ import annotations

from bisect import bisect_left
from typing import Callable

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from daqn.planner.model import FactoredModel
from daqn.planner.planner import head_of

__all__ = ["L1StateTags", "OptionRelabeler", "tag_l1_states", "RELABEL_KEYS"]

RELABEL_KEYS = ("l1_state", ("next", "l1_state"), ("run_end", "l1_state"), "run_steps_left")


def _indices(model: FactoredModel, rows: torch.Tensor) -> torch.Tensor:
    """Planner state index of each abstract state row (-1 when the planner has not seen it)."""
    flat = rows.reshape(-1, rows.shape[-1]).tolist()
    get = model.state_index.get
    return torch.tensor([get(tuple(r), -1) for r in flat], dtype=torch.int64).reshape(rows.shape[:-1])


def tag_l1_states(batch: TensorDictBase, model: FactoredModel) -> TensorDictBase:
    """Write ``l1_state`` (index of the running option's start, i.e. of F(s)) and
    ``("next", "l1_state")`` (index of F(s')) into a collector batch, in place."""
    batch.set("l1_state", _indices(model, batch.get("option_start")))
    batch.set(("next", "l1_state"), _indices(model, batch.get(("next", "abstract"))))
    return batch


class L1StateTags(Transform):
    """Replay transform: ``extend`` tags each batch with :func:`tag_l1_states` before it is stored.

    Appended to the :class:`~daqn.agents.replay.OptionReplayBuffer` (``rb.append_transform``),
    its inverse runs first on every batch, so any loop that calls ``rb.extend(batch)`` stores the
    keys the relabeler and the success replay read; its forward leaves samples as they are.

    Args:
        model: callable returning the planner's current model (a checkpoint replaces it).
    """

    def __init__(self, model: Callable[[], FactoredModel]):
        super().__init__(in_keys=[], out_keys=[])
        self.model = model

    def _inv_call(self, batch: TensorDictBase) -> TensorDictBase:
        return tag_l1_states(batch, self.model())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict


class OptionRelabeler:
    """Rewrites a share of a sampled batch to options that apply at each transition's state.

    Args:
        model: the planner's :class:`~daqn.planner.model.FactoredModel` (read at every call, so
            options discovered since the transition was stored are candidates too), or a
            callable returning it (the planner replaces its model when a checkpoint loads).
        num_heads: callable giving the number of L0 heads allocated (candidates need a head).
        fraction: probability that a transition is relabelled (0 = the paper: own option only).
        gamma: discount of the relabelled Monte-Carlo return (the replay's).
        seed: seed of the choice of transitions and options.
    """

    def __init__(self, model: FactoredModel | Callable[[], FactoredModel], num_heads: Callable[[], int],
                 fraction: float = 0.5, gamma: float = 0.99, seed: int | None = None):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"OptionRelabeler: fraction must be in [0, 1], got {fraction}")
        self._model = model if callable(model) else (lambda: model)
        self.num_heads, self.fraction, self.gamma = num_heads, float(fraction), float(gamma)
        self.rng = np.random.default_rng(seed)
        self.relabelled = 0  # transitions whose option was redrawn among their state's options (own included)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.fraction == 0.0:
            return batch
        model, heads = self._model(), int(self.num_heads())
        n = batch.shape[0]
        rows = np.flatnonzero(self.rng.random(n) < self.fraction)
        if rows.size == 0:
            return batch
        start = batch.get("l1_state").reshape(n).tolist()
        nxt = batch.get(("next", "l1_state")).reshape(n).tolist()
        end = batch.get(("run_end", "l1_state")).reshape(n).tolist()
        option = batch.get("head")
        reward = batch.get(("next", "option_reward"))
        mc_return = batch.get("mc_return")
        steps_left = batch.get("run_steps_left").reshape(n)
        new_head, new_reward, new_success, picked = [], [], [], []
        for i, u in zip(rows.tolist(), self.rng.random(rows.size).tolist()):
            s = start[i]
            if s < 0:
                continue
            options, goals = model.option_goals(s)  # increasing: the first k have a head (head_of(o) = o + 1)
            k = bisect_left(options, heads - 1)
            if k == 0:
                continue
            j = int(u * k)
            goal = goals[j]  # -1: a goal state not seen yet, so neither the next nor the last state
            picked.append(i)
            new_head.append(head_of(options[j]))
            new_reward.append(float(goal >= 0 and nxt[i] == goal))
            new_success.append(float(goal >= 0 and end[i] == goal))
        if not picked:
            return batch
        dev = option.device
        idx = torch.tensor(picked, dtype=torch.int64, device=dev)
        option[idx] = torch.tensor(new_head, dtype=option.dtype, device=dev)
        reward.view(n)[idx] = torch.tensor(new_reward, dtype=reward.dtype, device=dev)
        discount = torch.pow(torch.tensor(self.gamma, device=dev), steps_left[idx].to(torch.float32))
        success = torch.tensor(new_success, dtype=torch.float32, device=dev)
        mc_return.view(n)[idx] = (success * discount).to(mc_return.dtype)
        self.relabelled += len(picked)
        return batch
