"""What a run's L1 planner has learnt and where its option runs went, read from a checkpoint.

``python -m daqn.planner_report RUN_DIR`` (or a ``checkpoint.pt``) prints one JSON object: the
figures that explain a stalled run (docs/results.md, Toy MR): states per value of each attribute,
explore runs spent and the states still exploring, option tries past the m that make an
option known (known options walking to the next frontier: travel), the weakest options, and
the weakest (start state, option) pairs: a head can fail from one start state while its
option's pooled rate looks fine.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

import numpy as np

from daqn.planner.planner import PAIR_MIN_EVAL_RUNS, RMaxPlanner


def planner_report(planner: RMaxPlanner, attribute_names=None, describe=None, max_listed: int = 20) -> dict:
    """A JSON-ready summary of ``planner``; ``describe(abstract) -> str`` names states."""
    m = planner.model
    names = list(attribute_names or (f"a{i}" for i in range(m.num_attributes)))
    describe = describe or (lambda a: " ".join(f"{n}={v}" for n, v in zip(names, a)))
    attrs = np.asarray(m.state_attrs, np.int64).reshape(-1, m.num_attributes)
    tries = m.tries.view()
    active = planner.vi.explore_active(m) if m.num_states else np.zeros(0, bool)
    exploring = sorted(np.flatnonzero(active).tolist(), key=lambda s: m.explore_count[s])
    rates = {o: m.success_rate(o) for o in range(m.num_options)}
    weak = sorted((o for o, r in rates.items() if r is not None and r < 0.5), key=lambda o: rates[o])
    pair_rates = {p: r for p in range(len(m.pair_state))
                  if (r := m.pair_success_rate(p, PAIR_MIN_EVAL_RUNS)) is not None}
    weak_pairs = sorted((p for p, r in pair_rates.items() if r < 0.5), key=lambda p: pair_rates[p])
    extra = planner.strategies.weak.extra_tries(m.num_options)
    return {
        "stats": planner.stats(),
        "states_by": {n: {str(v): c for v, c in sorted(Counter(attrs[:, i].tolist()).items())}
                      for i, n in enumerate(names)},
        "explore_runs": int(m.explore_count.view().sum()),
        "option_tries": int(tries.sum()),
        "option_tries_past_m": int(np.maximum(tries - planner.vi.m, 0).sum()),
        "exploring": [{"state": describe(m.state_attrs[s]), "explore_runs": int(m.explore_count[s])}
                      for s in exploring[:max_listed]],
        # successes: of every run, training ones included (a random walk's share at epsilon 1);
        # written_off_at: the tries after which R-Max stops valuing it (m_weak, plus any retries)
        "weakest_options": [{"option": o, "diff": [list(t) for t in m.option_diff[o]],
                             "tries": int(tries[o]), "successes": int(m.successes[o]), "success_rate": rates[o],
                             "written_off_at": int(planner.vi.m_weak + extra[o])} for o in weak[:max_listed]],
        "weakest_start_states": [
            {"state": describe(m.state_attrs[m.pair_state[p]]), "option": m.pair_option[p],
             "evaluation_runs": len(m.pair_eval_results[p]), "success_rate": pair_rates[p],
             "option_success_rate": rates[m.pair_option[p]]} for p in weak_pairs[:max_listed]],
    }


def _abstraction_of(config: dict):
    """The run's AbstractionSpec, rebuilt from its env config (None when that fails)."""
    try:
        from hydra.utils import instantiate

        from daqn.config import saved_run_config

        env = instantiate(saved_run_config(config).env, seed=0, _recursive_=False)
        spec = env.abstraction
        env.close()
        return spec
    except Exception as err:  # noqa: BLE001 - names are a convenience; numbers are the report
        print(f"warning: attribute names unavailable ({type(err).__name__}: {err})", file=sys.stderr)
        return None


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="a run directory or its checkpoint.pt")
    parser.add_argument("--max-listed", type=int, default=20, help="states / options listed at most")
    parser.add_argument("--graph", default=None, metavar="PNG",
                        help="also draw the abstract graph (states coloured by value, edges by success) to PNG")
    args = parser.parse_args(argv)
    from daqn.checkpoint import load_run_or_exit

    path, ckpt = load_run_or_exit(parser, args.path)
    planner_state = ckpt.get("agent", {}).get("planner")
    if planner_state is None:
        parser.error(f"{path} holds no planner (not a DAQN run)")
    planner = RMaxPlanner.from_config(planner_state["config"])
    planner.load_state_dict(planner_state)
    spec = _abstraction_of(ckpt.get("config", {}))
    report = {"checkpoint": str(path), "frames": ckpt.get("frames"),
              **planner_report(planner, spec.attributes if spec else None,
                               spec.describe if spec else None, args.max_listed)}
    if args.graph:
        from daqn.planner.graph import draw_graph

        stats = report["stats"]
        report["graph"] = draw_graph(planner, args.graph, describe=spec.describe if spec else None,
                                     title=f"L1 graph at {ckpt.get('frames')} frames: {stats['l1_states']} states, "
                                           f"{stats['l1_options']} options")
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
