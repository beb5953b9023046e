"""Success replay: a share of each L0 batch from runs that reached an option's goal, balanced over options.

Why: the paper's L0 sets an option's epsilon to 1 minus its evaluation success, so an option a
random walk seldom completes (a corridor between traps) runs at epsilon 1, succeeds perhaps once
in a hundred tries and is judged on those tries ("when the transition cannot be consistently
completed by a random policy, this method tends to fail"). Its few successful runs, and the
explore run that discovered it, sit among a million uniformly replayed transitions shared by a
hundred heads: its head almost never sees a reward. Every run from abstract state z that ended
in state g is a successful run of the option z -> g, whichever head ran it (explore runs
included; the reward and Monte-Carlo return are recomputed for that option, as in
:mod:`daqn.agents.relabel`). Drawing a share of each batch from such runs, a (start state,
goal) pair at a time rather than a row at a time, gives every known option's head its
successes, however rare (an option that applies in several states is drawn once per state).

The index (storage rows grouped by the option their run achieved) is rebuilt every
``rebuild_every`` calls from the replay's ``l1_state`` / ``run_end_l1_state`` columns (the
:data:`~daqn.agents.relabel.RELABEL_KEYS`); rows overwritten since are dropped when drawn.

Example:
    >>> success = SuccessReplay(replay, lambda: planner.model, lambda: qnet.num_heads, fraction=0.25)  # doctest: +SKIP
    >>> batch = success(replay.sample())  # doctest: +SKIP
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase

from daqn.planner.model import FactoredModel
from daqn.planner.planner import head_of

__all__ = ["SuccessReplay"]


class SuccessReplay:
    """Replaces ``round(fraction * batch)`` rows of a batch with rows of runs that reached a goal.

    Args:
        replay: the :class:`~daqn.agents.replay.OptionReplayBuffer` (stores the relabel keys).
        model: callable returning the planner's :class:`~daqn.planner.model.FactoredModel`.
        num_heads: callable giving the number of L0 heads allocated (:func:`~daqn.planner.planner.head_of`).
        fraction: share of each batch drawn from successful runs (0 = the paper).
        gamma: discount of the recomputed Monte-Carlo return (the replay's).
        rebuild_every: calls between two rebuilds of the index.
        seed: seed of the draws.
    """

    def __init__(self, replay, model: Callable[[], FactoredModel], num_heads: Callable[[], int],
                 fraction: float = 0.25, gamma: float = 0.99, rebuild_every: int = 1000,
                 seed: int | None = None):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"SuccessReplay: fraction must be in [0, 1], got {fraction}")
        if rebuild_every < 1:
            raise ValueError(f"SuccessReplay: rebuild_every must be >= 1, got {rebuild_every}")
        self.replay, self._model, self.num_heads = replay, model, num_heads
        self.fraction, self.gamma, self.rebuild_every = float(fraction), float(gamma), int(rebuild_every)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(int(seed))
        self.drawn = 0  # rows replaced so far
        self._calls = 0
        self._groups: list[tuple[int, torch.Tensor, int, int]] = []  # (option, rows, start, end)

    def rebuild(self) -> None:
        """Group the stored rows by the option their run achieved (rows of runs that ended where they began,
        in an unknown state or in no option's goal are left out)."""
        self._groups = []
        if len(self.replay) == 0:
            return
        model = self._model()
        start = self.replay.column("l1_state").to(torch.int64).reshape(-1)
        end = self.replay.column("run_end_l1_state").to(torch.int64).reshape(-1)
        moved = ((start >= 0) & (end >= 0) & (start != end)).nonzero().squeeze(-1)
        if moved.numel() == 0:
            return
        width = model.num_states  # > every stored index: states are never removed
        pair = start[moved] * width + end[moved]
        pairs, inverse = torch.unique(pair, return_inverse=True)
        order = torch.argsort(inverse, stable=True)
        counts = torch.bincount(inverse, minlength=pairs.numel())
        bounds = (torch.cumsum(counts, 0) - counts).tolist()
        for p, first, count in zip(pairs.tolist(), bounds, counts.tolist()):
            s, e = divmod(p, width)
            goal = model.state_attrs[e]
            option = next((o for o in model.applicable_options(s) if model.goal_of(s, o) == goal), None)
            if option is not None:
                self._groups.append((option, moved[order[first:first + count]], s, e))

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.fraction == 0.0:
            return batch
        if self._calls % self.rebuild_every == 0:
            self.rebuild()
        self._calls += 1
        heads = int(self.num_heads())
        groups = [g for g in self._groups if head_of(g[0]) < heads]
        k = int(round(self.fraction * batch.shape[0]))
        if not groups or k == 0:
            return batch
        # a (start state, goal) pair of a known option uniformly, then a step of one of its runs
        which = torch.randint(len(groups), (k,), generator=self.generator).tolist()
        index = torch.tensor([int(groups[w][1][torch.randint(groups[w][1].numel(), (1,), generator=self.generator)])
                              for w in which])
        rows = self.replay.rows(index)
        wanted = {int(i): groups[w] for i, w in zip(index.tolist(), which)}
        keep, heads_of = [], []
        for j, (i, s, e) in enumerate(zip(rows["index"].tolist(), rows["l1_state"].tolist(),
                                          rows["run_end", "l1_state"].tolist())):
            option, _, gs, ge = wanted[i]
            if (s, e) == (gs, ge):  # not overwritten by a later run since the rebuild
                keep.append(j)
                heads_of.append(head_of(option))
        if not keep:
            return batch
        rows = rows[torch.tensor(keep)]
        n = len(keep)
        rows.set("option", torch.tensor(heads_of, dtype=rows["option"].dtype, device=rows.device))
        last = rows["next", "l1_state"] == rows["run_end", "l1_state"]
        rows["next", "option_reward"].copy_(last.to(rows["next", "option_reward"].dtype).reshape(n, 1))
        discount = torch.pow(torch.tensor(self.gamma), rows["run_steps_left"].to(torch.float32))
        rows["mc_return"].copy_(discount.reshape(n, 1).to(rows["mc_return"].dtype))
        batch[:n] = rows.select(*batch.keys(True, True)).to(batch.device)
        self.drawn += n
        return batch

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self._calls = 0  # rebuild at the next call: the index is not saved
