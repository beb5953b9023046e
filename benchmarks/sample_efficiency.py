"""Sample-efficiency runs of the paper (hours on CPU): launch ``daqn-train`` multiruns, then plot.

Experiments (seeds 0..2 by default; each is one Hydra multirun under ``--root``):

* ``four_rooms``: DAQN, Double DQN and IM on Four Rooms, 0.5M frames (target: DAQN solves it
  within 0.5M; the paper's baselines score 0).
* ``toy_mr``: the project's Toy MR map, single life, 5M frames: DAQN (``agent=daqn``, the
  recipe, and ``agent=daqn_paper``), DAQN with the oracle L0 (``agent.l0=oracle``), Double DQN
  (``agent=ddqn``) and IM (``agent=im``).
* ``toy_mr_original``: the same agents on the original map
  (``../shared/reference/original-daqn-maps/full_mr_map.txt`` + ``full_mr_map_abs.txt`` via
  ``env.map_file=... env.sector_file=...``); target: solved within 5M frames (the original
  code's own log: all 24 rooms and evaluation 1.00 at 3.25M steps, under ``eval=original``).
* ``four_rooms_steady``: the evaluation-dip testbed, Four Rooms (original map) evaluated at L0
  epsilon 0.001, 0.5M frames: ``agent=daqn`` against the same recipe without its repeat guard
  (``agent.acting=epsilon_greedy``: a greedy head may loop on a wall bump or between two cells).
* ``ablation``: the components of ``agent=daqn`` on the original map, 2M frames: the full recipe and
  the recipe minus each component (``--seeds 0,1``).
* ``candidates``: the other way round, the recipe plus each change proposed for it, same map
  and budget.

Toy MR experiments evaluate under ``eval=original`` (the original code's protocol, as its log
was read), Four Rooms under ``eval=quick``. After the runs, ``daqn-plot`` draws evaluation
reward and rooms discovered against frames
(``<root>/<experiment>.png``) and :func:`summarise` writes ``<root>/<experiment>_summary.json``:
per run, the first frame with ``eval_reward >= --solve-reward``, the final and best evaluation
reward and the most rooms discovered.

Usage::

    .venv/bin/python -m benchmarks.sample_efficiency --dry-run            # print the commands
    .venv/bin/python -m benchmarks.sample_efficiency four_rooms --seeds 0,1,2
    .venv/bin/python -m benchmarks.sample_efficiency toy_mr_original --frames 5000000
    .venv/bin/python -m benchmarks.sample_efficiency --summarise-only toy_mr   # re-plot, re-summarise
    .venv/bin/python -m benchmarks.sample_efficiency ablation --seeds 0,1 --collect docs/results/data
    # one cell at a time, two side by side on 2 cores, continued in a later session with --resume
    .venv/bin/python -m benchmarks.sample_efficiency ablation --agents daqn_no_relabel --seeds 0 [--resume]
    # pipeline smoke test (minutes): tiny budget, one seed, scratch root
    .venv/bin/python -m benchmarks.sample_efficiency four_rooms --seeds 0 --frames 3000 \
        --eval-every 1000 --eval-frames 500 --root /tmp/se_smoke
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ORIGINAL_MAPS = REPO.parent / "shared" / "reference" / "original-daqn-maps"
BIN = Path(sys.executable).parent

#: (label, Hydra overrides) of the agents compared on Toy MR
TOY_MR_AGENTS = (
    ("daqn", ("agent=daqn",)),
    ("daqn_paper", ("agent=daqn_paper",)),
    ("daqn_oracle", ("agent=daqn", "agent.l0=oracle", "agent.name=daqn_oracle")),
    ("ddqn", ("agent=ddqn",)),
    ("im", ("agent=im",)),
)

#: the components of ``agent=daqn`` the ablation weighs: name -> the override that leaves it out
#: (the paper's setting). Runs started before they were folded into the preset (2026-12-18) typed
#: them on; the resolved configs are the same, so those runs resume under these cells.
RECIPE_COMPONENTS = {
    "shared_budgets": "agent.planner.explore_scope=state",
    "success_replay": "agent.success_fraction=0.0",
    "relabel": "agent.relabel_fraction=0.0",
    "sibling_heads": "agent.network.head_init=fresh",
    "weak_retries": "agent.planner.m_weak=null",
    # added to the recipe on 2026-12-18 (the repeat guard) and 2026-12-22 (the planner's three)
    "repeat_guard": "agent.acting=epsilon_greedy",
    "predicted_states": "agent.planner.unseen_states=stay",
    "per_state_outcomes": "agent.planner.outcomes=pooled",
    "eval_over_tried": "agent.planner.eval_options=known",  # evaluation only: training is the same
    # later on 2026-12-22: a weak option written off at m_weak is retried after a rest
    "weak_rests": "agent.planner.weak_options=write_off",
    # 2026-12-25: counted option differences (the candidate counted_diffs before)
    "counted_diffs": "agent.planner.option_diffs=absolute",
}


#: changes proposed for ``agent=daqn``, measured as the recipe plus each one on the ablation's map and
#: budget before it may go into the preset: name -> the override that adds it
RECIPE_CANDIDATES = {
    # proposed by the noisy-skills testbed (l1_testbed.py --skill-epsilon 0.1, seed 0: all 24 rooms
    # at 1.55M frames instead of 2.13M); measured 2026-12-25 and not kept: the testbed's 24 rooms on
    # 1 of 3 seeds against 2 of 3, the learned L0's 22 / 21 rooms at 2M (docs/results.md, Candidates)
    "l1_gamma_0_95": "agent.planner.gamma=0.95",
}


def recipe_variant(label: str, *overrides: str) -> tuple[str, tuple[str, ...]]:
    """``agent=daqn`` with ``overrides``, logged under ``label`` so its runs keep their own directory."""
    return label, ("agent=daqn", f"agent.name={label}", *overrides)


def ablation_agents() -> tuple[tuple[str, tuple[str, ...]], ...]:
    """The full recipe (``agent=daqn``) and the recipe minus each of :data:`RECIPE_COMPONENTS`."""
    return (recipe_variant("daqn_full"),
            *(recipe_variant(f"daqn_no_{name}", off) for name, off in RECIPE_COMPONENTS.items()))


def candidate_agents() -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``agent=daqn`` plus each of :data:`RECIPE_CANDIDATES` (the recipe itself is the ablation's
    ``daqn_full`` and the ``toy_mr_original`` experiment's ``daqn``)."""
    return tuple(recipe_variant(f"daqn_{name}", on) for name, on in RECIPE_CANDIDATES.items())


@dataclass
class Experiment:
    """One figure of the paper: an env, its agents, a frame budget and the paper's target."""

    name: str
    env_overrides: tuple[str, ...]
    agents: tuple[tuple[str, tuple[str, ...]], ...]
    frames: int
    target: str
    extra: tuple[str, ...] = field(default_factory=tuple)
    protocol: str = "quick"  # the evaluation protocol (conf/eval/); comparisons with the original log: original


def experiments() -> dict[str, Experiment]:
    original = (f"env.map_file={ORIGINAL_MAPS / 'full_mr_map.txt'}",
                f"env.sector_file={ORIGINAL_MAPS / 'full_mr_map_abs.txt'}")
    recipe_env, recipe_frames = ("env=toy_mr", "env.lives=1", *original), 2_000_000
    return {
        "four_rooms": Experiment("four_rooms", ("env=four_rooms",),
                                 tuple(a for a in TOY_MR_AGENTS if "oracle" not in a[0]), 500_000,
                                 "DAQN solved (eval reward 1) within 0.5M frames; DDQN and IM score 0"),
        "toy_mr": Experiment("toy_mr", ("env=toy_mr", "env.lives=1"), TOY_MR_AGENTS, 5_000_000,
                             "DAQN solves single-life Toy MR; DDQN and IM never leave the first room",
                             protocol="original"),
        "toy_mr_original": Experiment("toy_mr_original", ("env=toy_mr", "env.lives=1", *original),
                                      TOY_MR_AGENTS, 5_000_000,
                                      "solved within 5M frames (original code: 24 rooms, evaluation 1.00 at 3.25M)",
                                      protocol="original"),
        "four_rooms_original": Experiment("four_rooms_original",
                                          ("env=four_rooms", f"env.map_file={ORIGINAL_MAPS / 'four_rooms.txt'}"),
                                          tuple(a for a in TOY_MR_AGENTS if a[0] in ("daqn", "daqn_paper")), 200_000,
                                          "evaluation >= 0.9 within 100k frames on 3/3 seeds"),
        # the evaluation-dip testbed: Four Rooms at the original protocol's L0 epsilon (0.001), where a
        # head that loops greedily (a wall bump, two cells) is not freed by random steps; the recipe
        # against the same recipe without its repeat guard
        "four_rooms_steady": Experiment("four_rooms_steady",
                                        ("env=four_rooms", f"env.map_file={ORIGINAL_MAPS / 'four_rooms.txt'}"),
                                        (("daqn", ("agent=daqn",)),
                                         recipe_variant("daqn_repeats", "agent.acting=epsilon_greedy")), 500_000,
                                        "no evaluation below 0.9 after the first >= 0.95 (eval epsilon 0.001)",
                                        extra=("eval.epsilon=0.001",)),
        # the recipe's two experiments share map, budget and protocol, so their cells compare
        "ablation": Experiment("ablation", recipe_env, ablation_agents(), recipe_frames,
                               "which components earn their place: rooms and evaluation at 1M and 2M, 2 seeds each",
                               protocol="original"),
        "candidates": Experiment("candidates", recipe_env, candidate_agents(), recipe_frames,
                                 "a change earns its place in agent=daqn: more rooms or evaluation "
                                 "at 1M and 2M than the recipe's own runs, 2 seeds", protocol="original"),
    }


def commands(exp: Experiment, seeds: str, root: Path, frames: int | None = None,
             eval_every: int | None = None, eval_frames: int | None = None,
             stop_at: float | None = None, agents: list[str] | None = None,
             resume: bool = False) -> list[list[str]]:
    """The ``daqn-train -m`` command lines of ``exp``: one multirun per agent, seeds swept.

    Each runs the experiment's evaluation protocol (``eval=...``); ``eval_every`` / ``eval_frames``
    change its schedule. ``stop_at`` ends each run at its first evaluation reward >= ``stop_at``
    (frames to solve is all a solved run has left to tell); ``agents`` keeps only those labels;
    ``resume`` continues runs stopped earlier (the same command plus ``resume=true``: each job's
    directory is fixed by its sweep and job number, and daqn-train refuses a resume that would
    change a run).

    Example:
        >>> cmd = commands(experiments()["four_rooms"], "0,1,2", Path("multirun/se"))[0]
        >>> "seed=0,1,2" in cmd and "total_frames=500000" in cmd
        True
    """
    if not seeds or any(not s.strip().isdigit() for s in seeds.split(",")):
        raise ValueError(f"seeds must be comma-separated non-negative integers, got {seeds!r}")
    frames = exp.frames if frames is None else int(frames)
    labels = [label for label, _ in exp.agents]
    unknown = sorted(set(agents or ()) - set(labels))
    if unknown:
        raise ValueError(f"unknown agents {unknown} for {exp.name}; choose from {', '.join(labels)}")
    stop = () if stop_at is None else (f"stop_at_eval_reward={stop_at}",)
    stop += ("resume=true",) if resume else ()
    schedule = [f"eval={exp.protocol}"]
    schedule += [f"eval.every_frames={eval_every}"] if eval_every is not None else []
    schedule += [f"eval.frames={eval_frames}"] if eval_frames is not None else []
    out = []
    for label, agent in exp.agents:
        if agents and label not in agents:
            continue
        sweep = root / exp.name / label
        out.append([
            str(BIN / "daqn-train"), "-m", *exp.env_overrides, *agent, f"seed={seeds}",
            f"total_frames={frames}", *schedule, "progress=false", f"hydra.sweep.dir={sweep}", *stop, *exp.extra,
        ])
    return out


def plot_command(exp: Experiment, root: Path, hold_last: bool = False) -> list[str]:
    """``daqn-plot`` of the experiment; ``hold_last`` for runs stopped once solved."""
    return [str(BIN / "daqn-plot"), str(root / exp.name), "--out", str(root / f"{exp.name}.png"),
            "--partial", *(["--hold-last"] if hold_last else [])]


def _float(cell: str) -> float:
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


def summarise_run(metrics_csv: Path, solve_reward: float = 1.0) -> dict:
    """First frame with ``eval_reward >= solve_reward``, final/best eval reward, most rooms.

    Also the two series the results tables quote: ``rooms_first_at`` (the first logged frame
    at which each new room count was reached, keys are counts) and ``eval_rewards`` (frame ->
    evaluation reward), so a table can be read off the summary instead of the CSV. Runs with
    ``eval.greedy=true`` add ``frames_to_solve_greedy`` and ``eval_rewards_greedy``, the same for
    the greedy-L0 evaluation (a random step beside a trap ends a single-life Toy MR episode, so
    evaluations at epsilon 0.01 stay below 1 there even with perfect skills). ``first_eval_at_0_95``
    and ``dips_below_0_9_after`` (the frames of the evaluations below 0.9 after it; None before it)
    read the recipe issue's steadiness criterion.
    """
    frames_solved, last_eval, best_eval, rooms, frames = None, math.nan, math.nan, 0, 0
    rooms_first_at, evals, greedy = {}, {}, {}
    with open(metrics_csv, newline="") as f:
        for row in csv.DictReader(f):
            frames = int(_float(row.get("frames")) or 0)
            reward = _float(row.get("eval_reward"))
            if not math.isnan(reward):
                evals[frames] = reward
                last_eval = reward
                best_eval = reward if math.isnan(best_eval) else max(best_eval, reward)
                if frames_solved is None and reward >= solve_reward:
                    frames_solved = frames
            if not math.isnan(g := _float(row.get("eval_reward_greedy"))):
                greedy[frames] = g
            r = _float(row.get("rooms_discovered"))
            if not math.isnan(r) and int(r) > rooms:
                rooms = int(r)
                rooms_first_at[rooms] = frames
    # the recipe issue's steadiness: after the first evaluation >= 0.95, evaluations below 0.9
    first_good = next((f for f, r in evals.items() if r >= 0.95), None)
    dips = None if first_good is None else [f for f, r in evals.items() if f > first_good and r < 0.9]
    return {"run": str(metrics_csv.parent), "frames": frames, "frames_to_solve": frames_solved,
            "final_eval_reward": last_eval, "best_eval_reward": best_eval, "max_rooms_discovered": rooms,
            "rooms_first_at": rooms_first_at, "eval_rewards": evals,
            "first_eval_at_0_95": first_good, "dips_below_0_9_after": dips,
            **({"frames_to_solve_greedy": next((f for f, g in greedy.items() if g >= solve_reward), None),
                "eval_rewards_greedy": greedy} if greedy else {})}


def summarise(exp: Experiment, root: Path, solve_reward: float = 1.0) -> dict:
    """Per-agent list of :func:`summarise_run` over every ``metrics.csv`` of the experiment."""
    out = {"experiment": exp.name, "target": exp.target, "solve_reward": solve_reward, "agents": {}}
    for label, _ in exp.agents:
        runs = sorted((root / exp.name / label).rglob("metrics.csv"))
        out["agents"][label] = [summarise_run(p, solve_reward) for p in runs]
    return out


def collect(exp: Experiment, root: Path, dest: Path) -> list[Path]:
    """Copy each run's ``metrics.csv`` and ``run_info.json`` to ``dest/<experiment>/<agent>/seed<N>/``,
    the layout of ``docs/results/data/`` that the results' tables and figures are drawn from."""
    import shutil

    copied = []
    for label, _ in exp.agents:
        for metrics in sorted((root / exp.name / label).rglob("metrics.csv")):
            info = metrics.parent / "run_info.json"
            seed = json.loads(info.read_text()).get("seed") if info.is_file() else metrics.parent.name
            target = dest / exp.name / label / f"seed{seed}"
            target.mkdir(parents=True, exist_ok=True)
            for source in (metrics, info):
                if source.is_file():
                    shutil.copyfile(source, target / source.name)
            copied.append(target / "metrics.csv")
    return copied


def main(argv=None) -> int:
    names = list(experiments())
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("experiments", nargs="*", default=names, help=f"any of {', '.join(names)} (default all)")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    parser.add_argument("--frames", type=int, default=None, help="override each experiment's frame budget")
    parser.add_argument("--root", default=str(REPO / "multirun" / "sample_efficiency"), help="output root")
    parser.add_argument("--eval-every", type=int, default=None,
                        help="frames between evaluations (default: the experiment's protocol)")
    parser.add_argument("--eval-frames", type=int, default=None,
                        help="frames per evaluation (default: the experiment's protocol)")
    parser.add_argument("--collect", default=None, metavar="DIR",
                        help="copy each run's metrics.csv to DIR/<experiment>/<agent>/seed<N>/ "
                             "(the repository's: docs/results/data)")
    parser.add_argument("--solve-reward", type=float, default=1.0, help="eval reward that counts as solved")
    parser.add_argument("--stop-when-solved", action="store_true",
                        help="end each run at its first evaluation reward >= --solve-reward")
    parser.add_argument("--agents", default=None, help="comma-separated agent labels (default all)")
    parser.add_argument("--resume", action="store_true", help="continue the runs from their checkpoints")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument("--summarise-only", action="store_true", help="skip training; plot and summarise")
    args = parser.parse_args(argv)
    table = experiments()
    unknown = [e for e in args.experiments if e not in table]
    if unknown:
        parser.error(f"unknown experiments {unknown}; choose from {', '.join(names)}")
    root = Path(args.root)
    for name in args.experiments:
        exp = table[name]
        try:
            todo = [] if args.summarise_only else commands(
                exp, args.seeds, root, args.frames, args.eval_every, args.eval_frames,
                args.solve_reward if args.stop_when_solved else None,
                args.agents.split(",") if args.agents else None, args.resume)
        except ValueError as err:
            parser.error(str(err))
        for cmd in [*todo, plot_command(exp, root, args.stop_when_solved)]:
            print(shlex.join(cmd), flush=True)
            if not args.dry_run:
                subprocess.run(cmd, check=cmd[0].endswith("daqn-train"), cwd=REPO)
        if not args.dry_run:
            summary = summarise(exp, root, args.solve_reward)
            path = root / f"{exp.name}_summary.json"
            path.write_text(json.dumps(summary, indent=2))
            print(json.dumps(summary))
            if args.collect:
                for copied in collect(exp, root, Path(args.collect)):
                    print(f"collected {copied}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
