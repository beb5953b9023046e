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
A pair is drawn in proportion to its option's need, ``floor + 1 - success rate``: on the original
Toy MR map at 2.05M frames seed 2's 490 pairs shared the draws evenly, and the option that held
it at 18 rooms (10% success) got 0.4% of them; the others' options averaged 0.97, and their own
runs already fill the uniform rows.

The index (storage rows grouped by the (start state, goal) pair their run achieved) is rebuilt every
``rebuild_every`` calls from the replay's ``l1_state`` / ``run_end_l1_state`` columns (the
:data:`~daqn.agents.relabel.RELABEL_KEYS`); rows overwritten since are dropped when drawn.

Example:
    >>> success = SuccessReplay(replay, lambda: planner.model, lambda: qnet.num_heads, fraction=0.25)  # doctest: +SKIP
    >>> batch = success.sample(32)  # doctest: +SKIP
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase

from daqn.planner.model import FactoredModel
from daqn.planner.planner import head_of

RUN_END_STATE = ("run_end", "l1_state")

__all__ = ["SuccessReplay"]


class SuccessReplay:
    """A sampler over the replay whose batches open with ``round(fraction * batch)`` rows of runs
    that reached a goal (fewer when drawn rows were overwritten since the index was built).

    Args:
        replay: the :class:`~daqn.agents.replay.OptionReplayBuffer` (stores the relabel keys).
        model: callable returning the planner's :class:`~daqn.planner.model.FactoredModel`.
        num_heads: callable giving the number of L0 heads allocated (:func:`~daqn.planner.planner.head_of`).
        fraction: share of each batch drawn from successful runs (0 = the paper).
        gamma: discount of the recomputed Monte-Carlo return (the replay's).
        rebuild_every: calls between two rebuilds of the index (and of the pairs' weights).
        floor: the weight a pair of an option at success rate 1 keeps (its option's need is 0).
        seed: seed of the draws.
        then: applied (in place) to the uniformly drawn rows of each batch, e.g. the
            :class:`~daqn.agents.relabel.OptionRelabeler`; the successful rows keep their option.
    """

    def __init__(self, replay, model: Callable[[], FactoredModel], num_heads: Callable[[], int],
                 fraction: float = 0.25, gamma: float = 0.99, rebuild_every: int = 1000,
                 seed: int | None = None, then: Callable[[TensorDictBase], TensorDictBase] | None = None,
                 floor: float = 0.1):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"SuccessReplay: fraction must be in [0, 1], got {fraction}")
        if not floor > 0.0:
            raise ValueError(f"SuccessReplay: floor must be > 0, got {floor}")
        if rebuild_every < 1:
            raise ValueError(f"SuccessReplay: rebuild_every must be >= 1, got {rebuild_every}")
        self.replay, self._model, self.num_heads, self.then = replay, model, num_heads, then
        self.fraction, self.gamma, self.rebuild_every = float(fraction), float(gamma), int(rebuild_every)
        self.floor = float(floor)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(int(seed))
        self.drawn = 0  # rows replaced so far
        self._calls = 0
        self._table: dict[str, torch.Tensor] | None = None  # the index, built by rebuild()

    def rebuild(self) -> None:
        """Index the stored rows by the (start state, goal state) pair of the run they belong to, for
        pairs that are a known option's move (rows of runs that ended where they began, in an unknown
        state or in no option's goal are left out). The index is one table of tensors: ``rows`` (the
        storage rows, a group after another), ``first`` / ``size`` (each group's slice), ``head``,
        ``start`` and ``end`` (each group's option head and states) and ``weight`` (its option's
        need: ``floor + 1 -`` its evaluation success rate, 1 before any evaluation run)."""
        self._table = None
        if len(self.replay) == 0:
            return
        model = self._model()
        start = self.replay.column("l1_state").to(torch.int64).reshape(-1)
        end = self.replay.column("run_end_l1_state").to(torch.int64).reshape(-1)
        moved = ((start >= 0) & (end >= 0) & (start != end)).nonzero().squeeze(-1)
        if moved.numel() == 0:
            return
        width = model.num_states  # > every stored index: states are never removed
        pairs, inverse = torch.unique(start[moved] * width + end[moved], return_inverse=True)
        counts = torch.bincount(inverse, minlength=pairs.numel())
        heads, needs = [], []
        rates = model.eval_success_rates()
        for p in pairs.tolist():
            s, e = divmod(p, width)
            option = next((o for o, goal in zip(*model.option_goals(s)) if goal == e), None)
            heads.append(-1 if option is None else head_of(option))
            needs.append(1.0 if option is None or rates[option] != rates[option] else 1.0 - rates[option])
        heads = torch.tensor(heads, dtype=torch.int64)
        known = heads >= 0
        if not known.any():
            return
        keep = known[inverse]  # rows of a known option's pair, grouped by pair
        rows = moved[keep][torch.argsort(inverse[keep], stable=True)]
        size = counts[known]
        self._table = {"rows": rows, "first": torch.cumsum(size, 0) - size, "size": size, "head": heads[known],
                       "start": pairs[known] // width, "end": pairs[known] % width,
                       "weight": self.floor + torch.tensor(needs, dtype=torch.float64)[known]}

    def __len__(self) -> int:
        return len(self.replay)

    def _draw(self, k: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Storage rows of ``k`` drawn successful runs (a (start state, goal) pair of a known option
        by its option's need, then a step of one of its runs) and the table groups they came from."""
        table = self._table
        if table is None or k == 0:
            return None
        eligible = (table["head"] < int(self.num_heads())).nonzero().squeeze(-1)
        if eligible.numel() == 0:
            return None
        which = eligible[torch.multinomial(table["weight"][eligible], k, replacement=True, generator=self.generator)]
        offset = (torch.rand(k, generator=self.generator) * table["size"][which]).long()
        return table["rows"][table["first"][which] + offset], which

    def _unchanged(self, index: torch.Tensor, which: torch.Tensor, start: torch.Tensor, end: torch.Tensor,
                   read: torch.Tensor) -> torch.Tensor:
        """Bool per drawn row: still the row the index was built from (``read`` is the storage row
        actually read, ``start`` / ``end`` its run's states)."""
        table = self._table
        return (read == index) & (start.reshape(-1).long() == table["start"][which]) \
            & (end.reshape(-1).long() == table["end"][which])

    def sample(self, batch_size: int) -> TensorDictBase:
        """A batch whose first rows are steps of successful runs, relabelled to the option their run
        achieved; the rest is drawn uniformly and passed through ``then`` (e.g. the relabeler).
        One read and one assembly of frames for the whole batch; rows overwritten since the index
        was built are dropped (the batch is then drawn again with the rows left)."""
        if self.fraction == 0.0:
            return self._then(self.replay.sample(batch_size))
        if self._calls % self.rebuild_every == 0:
            self.rebuild()
        self._calls += 1
        drawn = self._draw(int(round(self.fraction * batch_size)))
        if drawn is None:
            return self._then(self.replay.sample(batch_size))
        index, which = drawn
        n = index.numel()
        batch = self.replay.sample(batch_size, include_index=index)
        kept = self._unchanged(index, which, batch.get("l1_state")[:n], batch.get(RUN_END_STATE)[:n],
                               batch.get("index")[:n])
        if not kept.all():  # rare: rows overwritten since the rebuild; draw again without them
            rows, intact = self.replay.intact_rows(index, with_mask=True)
            names = [self.replay.stored_name(key) for key in ("l1_state", RUN_END_STATE)]
            kept = self._unchanged(index[intact], which[intact], rows[names[0]], rows[names[1]], rows["index"])
            rows, which = rows[kept], which[intact][kept]
            n = int(which.numel())
            batch = self.replay.sample(batch_size, include=rows if n else None)
        heads = self._table["head"][which]
        if n < batch_size:
            self._then(batch[n:])  # a view: the relabeler writes through to the batch
        if n:
            head = batch.get("head")
            head[:n] = heads.to(dtype=head.dtype, device=head.device)
            last = batch.get(("next", "l1_state"))[:n] == batch.get(RUN_END_STATE)[:n]
            reward = batch.get(("next", "option_reward"))
            reward[:n] = last.reshape(reward[:n].shape).to(reward.dtype)
            mc_return = batch.get("mc_return")
            discount = torch.pow(torch.tensor(self.gamma, dtype=torch.float64), batch.get("run_steps_left")[:n].double())
            mc_return[:n] = discount.reshape(mc_return[:n].shape).to(mc_return.dtype)
            self.drawn += n
        return batch

    def _then(self, batch: TensorDictBase) -> TensorDictBase:
        return batch if self.then is None else self.then(batch)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self._calls, self._table = 0, None  # rebuild at the next call: the index is not saved
