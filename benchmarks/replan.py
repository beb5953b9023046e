"""Replanning time of RMaxPlanner on synthetic abstract graphs (target <= 5 ms at 1,000 states).

A synthetic graph has ``rooms = size // 2`` rooms, each linked to 4 random rooms, and a key
bit, so every abstract state (room, key) has 4 applicable room-move options (shared across
key values by factoring) plus a key-pickup option in some rooms. Every option is known and
has two outcomes (success, or no change). One "update" is one finished option run
(``planner.record``: model update + warm-started value iteration); we report the median.

With ``explore_scope="local"`` the rooms are the joint location and every state has one explore
run to share (a budget of 0 would leave nothing to share), so the figure includes what this
scope adds to every replan: the grouping into shared budgets and the check for anything left.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/replan.py``
"""
from __future__ import annotations

import json
import time

import numpy as np

from daqn.planner import PlannerStrategies, RMaxPlanner


def build_planner(size: int, seed: int = 0, m: int = 5, explore_scope: str = "state") -> RMaxPlanner:
    rng = np.random.default_rng(seed)
    rooms = max(2, size // 2)
    local = explore_scope == "local"
    planner = RMaxPlanner(2, 1, m=m, n_explore=int(local), head_capacity=10**9, seed=seed,
                          joint_attributes=[[0]] if local else (),
                          strategies=PlannerStrategies.named(explore_scope=explore_scope))
    model = planner.model
    for r in range(rooms):
        for k in (0, 1):
            planner.observe_state((r, k), (r % 7 == 0,))  # reached alive, as in a run
    for r in range(rooms):
        preds = (r % 7 == 0,)
        for t in rng.choice(rooms, 4, replace=False):
            if t == r:
                continue
            o = model.add_option(((0, r, int(t)),), preds)
            for i in range(m):
                diff = model.option_diff[o] if i else ()
                model.record_outcome(o, diff, reward=float(t == rooms - 1), terminal=bool(t == rooms - 1))
        if preds[0]:
            o = model.add_option(((1, 0, 1),), preds)
            for _ in range(m):
                model.record_outcome(o, ((1, 0, 1),), reward=0.0, terminal=False)
    planner.replan()
    return planner


def measure_replan_ms(sizes=(100, 1000, 5000), updates: int = 50, seed: int = 0,
                      explore_scope: str = "state") -> dict:
    """Median ms of one model update + warm-started replan, per number of abstract states."""
    out = {}
    for size in sizes:
        planner = build_planner(size, seed, explore_scope=explore_scope)
        rng = np.random.default_rng(seed + 1)
        model = planner.model
        record_ms, replan_ms, sweeps = [], [], []
        for _ in range(updates):
            s = int(rng.integers(model.num_states))
            opts = model.applicable_options(s)
            if not opts:
                continue
            o = int(opts[rng.integers(len(opts))])
            choice = planner.choice_for(model.state_attrs[s], model.state_preds[s], o)
            ok = rng.random() < 0.8
            end = tuple(int(v) for v in choice.goal) if ok else model.state_attrs[s]
            t0 = time.perf_counter()
            planner.record(choice, 0.0, end, model.state_preds[model.state_index[end]], False)
            record_ms.append((time.perf_counter() - t0) * 1e3)
            replan_ms.append(planner.last_replan_ms)
            sweeps.append(planner.last_sweeps)
        out[str(model.num_states)] = {
            "median_record_ms": float(np.median(record_ms)),
            "median_replan_ms": float(np.median(replan_ms)),
            "p95_replan_ms": float(np.percentile(replan_ms, 95)),
            "median_sweeps": float(np.median(sweeps)),
            "max_sweeps": int(np.max(sweeps)),
            "pairs": len(model.pair_state),
            "entries": len(model.entry_pair),
        }
    return out


if __name__ == "__main__":
    print(json.dumps(measure_replan_ms(), indent=2))
