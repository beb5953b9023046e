"""``daqn-plot``: the paper's figures (evaluation reward and rooms discovered against frames).

Finds every ``metrics.csv`` below the given directories (single runs or a Hydra multirun tree),
names each run by agent / seed / env (from ``.hydra/config.yaml`` + ``.hydra/hydra.yaml``, else
``run_info.json``, else the directory name), puts the seeds of one agent on a common frame grid
(linear interpolation inside each run's own range) and draws the mean with a shaded spread.

Example:
    daqn-plot multirun/2026-12-14/12-00-00 --out fig.png --spread std
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

DEFAULT_METRICS = ("eval_reward", "rooms_discovered")
METRIC_TITLES = {"eval_reward": "Evaluation reward", "rooms_discovered": "Rooms discovered",
                 "eval_reward_greedy": "Evaluation reward, greedy L0"}
# The paper's colours: DAQN blue, Double DQN green, IM orange.
AGENT_COLORS = {"daqn": "tab:blue", "ddqn": "tab:green", "double_dqn": "tab:green", "dqn": "tab:green",
                "im": "tab:orange", "intrinsic": "tab:orange", "pseudocount": "tab:orange"}
GROUP_KEYS = ("agent", "env", "run")


@dataclass
class Run:
    """One run: where it lives, who it is, and its metrics columns (NaN = empty cell)."""

    path: Path
    agent: str
    seed: int | None
    env: str | None
    columns: dict[str, np.ndarray] = field(default_factory=dict)


def find_metrics_files(dirs: Sequence[str | Path]) -> list[Path]:
    """Every ``metrics.csv`` at or below ``dirs`` (sorted); FileNotFoundError naming the dirs if none."""
    found: set[Path] = set()
    for d in dirs:
        d = Path(d)
        if d.is_file() and d.name == "metrics.csv":
            found.add(d.resolve())
        elif d.is_dir():
            found.update(p.resolve() for p in d.rglob("metrics.csv") if p.is_file())
    if not found:
        searched = ", ".join(str(Path(d)) for d in dirs) or "(no directories given)"
        raise FileNotFoundError(f"no metrics.csv found at or below: {searched}")
    return sorted(found)


MAX_WARNINGS_PER_FILE = 5


def read_metrics(path: str | Path, x: str = "frames") -> dict[str, np.ndarray]:
    """Read metrics.csv into float columns (empty cell = NaN, a metric not logged at that row).

    A corrupt file is not drawn silently: each problem is warned on stderr with the file and its
    line number (line 1 = header). Rows that cannot be placed on the ``x`` axis are dropped: a
    wrong cell count, an unfinished last line (no newline: a run killed mid-write), an ``x`` cell
    that is empty, not a number or not finite, and ``x`` not above the last kept row's (a repeat,
    or a resumed run that was not truncated). A metric cell that is not a finite number is read
    as missing. A file that is not UTF-8 CSV text, is empty or repeats a column name is refused
    (ValueError naming it).
    """
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as err:
        raise ValueError(f"{path}: cannot be read: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte at offset {err.start}), not a metrics.csv") from None
    problems: list[str] = []
    unfinished = None
    cut = text.rfind("\n") + 1
    if cut and cut < len(text):
        unfinished = f"line {text.count(chr(10), 0, cut) + 1}: last line has no newline (a run killed mid-write?): row dropped"
        text = text[:cut]
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        if not header:
            raise ValueError(f"{path}: empty file, expected a header row")
        repeated = sorted({name for name in header if header.count(name) > 1})
        if repeated:
            raise ValueError(f"{path}: header names column(s) {repeated} more than once")
        x_col = header.index(x) if x in header else None
        rows: list[list[float]] = []
        last_x, last_x_cell, last_x_line = -np.inf, "", 0
        for cells in reader:
            line = reader.line_num
            if not cells:  # a blank line holds no row
                continue
            if len(cells) != len(header):
                problems.append(f"line {line}: {len(cells)} cells, the header has {len(header)}: row dropped")
                continue
            if x_col is not None:
                value, problem = _to_float(cells[x_col])
                if problem or cells[x_col] == "":
                    problems.append(f"line {line}: {x} cell {problem or 'is empty'}: row dropped")
                    continue
                if value <= last_x:
                    how = "repeats" if value == last_x else "is below"
                    problems.append(f"line {line}: {x} {cells[x_col]} {how} {x} {last_x_cell} of line "
                                    f"{last_x_line}: row dropped")
                    continue
                last_x, last_x_cell, last_x_line = value, cells[x_col], line
            values = []
            for name, cell in zip(header, cells):
                value, problem = _to_float(cell)
                if problem:
                    problems.append(f"line {line}: {name} cell {problem}: read as missing")
                values.append(value)
            rows.append(values)
    except csv.Error as err:
        raise ValueError(f"{path}, line {reader.line_num}: not a CSV file ({err})") from None
    if unfinished:
        problems.append(unfinished)
    _warn(path, problems, len(rows))
    table = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {name: table[:, i] for i, name in enumerate(header)}


def _to_float(cell: str) -> tuple[float, str | None]:
    """(value, problem): empty = NaN without a problem; text, NaN and inf are problems."""
    if cell == "":
        return np.nan, None
    try:
        value = float(cell)
    except ValueError:
        return np.nan, f"{cell!r} is not a number"
    if not np.isfinite(value):
        return np.nan, f"{cell!r} is not finite"
    return value, None


def _warn(path, problems: list[str], kept: int) -> None:
    for problem in problems[:MAX_WARNINGS_PER_FILE]:
        print(f"daqn-plot: warning: {path}, {problem}", file=sys.stderr)
    if len(problems) > MAX_WARNINGS_PER_FILE:
        print(f"daqn-plot: warning: {path}: {len(problems) - MAX_WARNINGS_PER_FILE} more problem(s) not shown "
              f"({kept} rows kept)", file=sys.stderr)


def read_run_identity(run_dir: str | Path) -> tuple[str, int | None, str | None]:
    """(agent, seed, env) of a run, from Hydra files, else run_info.json, else the dir name."""
    run_dir = Path(run_dir)
    hydra_cfg = run_dir / ".hydra" / "config.yaml"
    if hydra_cfg.is_file():
        import yaml

        cfg = yaml.safe_load(hydra_cfg.read_text()) or {}
        agent_cfg = cfg.get("agent")
        agent = agent_cfg.get("name") if isinstance(agent_cfg, dict) else agent_cfg
        if agent is None:
            agent = _hydra_choice(run_dir, "agent")
        env_cfg = cfg.get("env")
        env = env_cfg.get("name") if isinstance(env_cfg, dict) else env_cfg
        if env is None:
            env = _hydra_choice(run_dir, "env")
        if agent is not None:
            return str(agent), _as_int(cfg.get("seed")), None if env is None else str(env)
    info = run_dir / "run_info.json"
    if info.is_file():
        try:
            data = json.loads(info.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{info}: not valid JSON ({err})") from err
        env = data.get("env")
        return str(data.get("agent", run_dir.name)), _as_int(data.get("seed")), None if env is None else str(env)
    return run_dir.name, None, None


def _hydra_choice(run_dir: Path, group: str) -> str | None:
    """The config group option Hydra picked (``hydra.runtime.choices``), if recorded."""
    hydra_yaml = run_dir / ".hydra" / "hydra.yaml"
    if not hydra_yaml.is_file():
        return None
    import yaml

    data = yaml.safe_load(hydra_yaml.read_text()) or {}
    choices = (data.get("hydra") or {}).get("runtime", {}).get("choices", {}) or {}
    return choices.get(group)


def _as_int(value) -> int | None:
    try:
        return None if value is None else int(value)
    except (TypeError, ValueError):
        return None


def load_runs(dirs: Sequence[str | Path], x: str = "frames") -> list[Run]:
    """Find and read every run below ``dirs`` (rows checked for increasing ``x``)."""
    runs = []
    for metrics_path in find_metrics_files(dirs):
        agent, seed, env = read_run_identity(metrics_path.parent)
        runs.append(Run(metrics_path.parent, agent, seed, env, read_metrics(metrics_path, x)))
    return runs


def aggregate(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray], grid_points: int = 200,
              common_range: bool = True, hold_last: bool = False):
    """Put several (x, y) series on one grid; returns grid, mean, low, high, std, count.

    Each series is interpolated linearly, never extrapolated. With ``common_range`` the grid
    covers only the x range every series reaches (no jumps where a seed ends); otherwise it
    covers their union and a shorter seed stops contributing where it ends. Series that do
    not overlap at all fall back to the union. ``hold_last`` covers the union and keeps each
    series at its last value after it ends: the reading for runs stopped once solved
    (``stop_at_eval_reward``), which would otherwise pull the mean down where they stop.
    """
    series = []
    for x, y in zip(xs, ys):
        keep = ~(np.isnan(x) | np.isnan(y))
        x, y = x[keep], y[keep]
        if len(x):
            order = np.argsort(x, kind="stable")
            series.append((x[order], y[order]))
    if not series:
        return None
    lo, hi = max(x[0] for x, _ in series), min(x[-1] for x, _ in series)
    if not common_range or hold_last or lo > hi:
        lo, hi = min(x[0] for x, _ in series), max(x[-1] for x, _ in series)
    grid = np.linspace(lo, hi, grid_points) if hi > lo else np.array([lo])
    stacked = np.full((len(series), len(grid)), np.nan)
    for i, (x, y) in enumerate(series):
        inside = (grid >= x[0]) & (grid <= x[-1])
        stacked[i, inside] = np.interp(grid[inside], x, y)
        if hold_last:
            stacked[i, grid > x[-1]] = y[-1]
    count = np.sum(~np.isnan(stacked), axis=0)
    covered = count > 0
    grid, stacked, count = grid[covered], stacked[:, covered], count[covered]
    return (grid, np.nanmean(stacked, 0), np.nanmin(stacked, 0), np.nanmax(stacked, 0),
            np.nanstd(stacked, 0), count)


def _group_name(run: Run, group_by: str) -> str:
    if group_by == "agent":
        return run.agent
    if group_by == "env":
        return run.env or "unknown env"
    return run.path.name


def plot_runs(
    dirs: Sequence[str | Path],
    x: str = "frames",
    group_by: str = "agent",
    metrics: Sequence[str] = DEFAULT_METRICS,
    spread: str = "minmax",
    grid_points: int = 200,
    common_range: bool = True,
    hold_last: bool = False,
) -> Figure:
    """Draw one row of panels per env (one panel per metric), one line per group with a spread.

    Args:
        dirs: run dirs or trees holding them (searched recursively for metrics.csv).
        x: column for the x axis.
        group_by: ``"agent"`` (seeds averaged), ``"env"`` or ``"run"`` (one line per run).
        metrics: columns to draw, one panel each.
        spread: ``"minmax"`` (min-max over seeds), ``"std"`` (mean +- one std) or ``"none"``.
        grid_points: size of the common x grid the seeds are interpolated on.
        common_range: draw a group only over the frames all its seeds reached
            (False: the union, with fewer seeds where some stop early).
        hold_last: keep a run that ended early at its last value (see :func:`aggregate`).
    """
    if group_by not in GROUP_KEYS:
        raise ValueError(f"group_by must be one of {list(GROUP_KEYS)}, got {group_by!r}")
    if spread not in ("minmax", "std", "none"):
        raise ValueError(f"spread must be 'minmax', 'std' or 'none', got {spread!r}")
    runs = load_runs(dirs, x)
    missing_x = [str(r.path) for r in runs if x not in r.columns]
    if missing_x:
        raise ValueError(f"x column {x!r} missing from metrics.csv in: {', '.join(missing_x)}")
    envs = sorted({r.env or "" for r in runs}) if group_by != "env" else [""]
    fig, axes = plt.subplots(len(envs), len(metrics), figsize=(5.5 * len(metrics), 3.8 * len(envs)),
                             squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    reserved = {matplotlib.colors.to_hex(c) for c in AGENT_COLORS.values()}
    colors = iter([c for c in cycle if matplotlib.colors.to_hex(c) not in reserved] + cycle * 10)
    color_of: dict[str, str] = {}
    for row, env in enumerate(envs):
        env_runs = [r for r in runs if group_by == "env" or (r.env or "") == env]
        groups: dict[str, list[Run]] = {}
        for run in env_runs:
            groups.setdefault(_group_name(run, group_by), []).append(run)
        for col, metric in enumerate(metrics):
            ax = axes[row][col]
            drawn = 0
            for name in sorted(groups):
                members = [r for r in groups[name] if metric in r.columns]
                agg = aggregate([r.columns[x] for r in members], [r.columns[metric] for r in members],
                                grid_points, common_range, hold_last)
                if agg is None:
                    continue
                grid, mean, low, high, std, _ = agg
                if name not in color_of:
                    color_of[name] = AGENT_COLORS.get(name.lower()) or next(colors)
                label = f"{name} (n={len(members)})" if len(members) > 1 else name
                ax.plot(grid, mean, color=color_of[name], label=label)
                if spread != "none" and len(members) > 1:
                    lo, hi = (low, high) if spread == "minmax" else (mean - std, mean + std)
                    ax.fill_between(grid, lo, hi, color=color_of[name], alpha=0.25, linewidth=0)
                drawn += 1
            title = METRIC_TITLES.get(metric, metric)
            ax.set_title(f"{env}: {title}" if env else title)
            ax.set_xlabel(x)
            ax.set_ylabel(title)
            ax.grid(alpha=0.3)
            if drawn:
                ax.legend(fontsize="small")
            else:
                ax.text(0.5, 0.5, f"no {metric} data", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``daqn-plot RUN_DIR... --out FIG.png``."""
    parser = argparse.ArgumentParser(prog="daqn-plot", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+", help="run dirs or multirun trees holding metrics.csv files")
    parser.add_argument("--out", required=True, help="output figure path (e.g. fig.png, fig.pdf)")
    parser.add_argument("--x", default="frames", help="x-axis column (default: frames)")
    parser.add_argument("--group-by", default="agent", choices=GROUP_KEYS, help="one line per ... (default: agent)")
    parser.add_argument("--metrics", nargs="+", default=list(DEFAULT_METRICS), help="columns to plot, one panel each")
    parser.add_argument("--spread", default="minmax", choices=("minmax", "std", "none"),
                        help="shaded band over seeds (default: minmax)")
    parser.add_argument("--partial", action="store_true",
                        help="also draw frames only some seeds reached (default: the range all seeds reached)")
    parser.add_argument("--hold-last", action="store_true",
                        help="a run that ended early keeps its last value (runs stopped once solved)")
    parser.add_argument("--dpi", type=int, default=120)
    args = parser.parse_args(argv)
    for missing in (d for d in args.run_dirs if not Path(d).exists()):
        print(f"daqn-plot: warning: {missing} does not exist", file=sys.stderr)
    try:
        fig = plot_runs(args.run_dirs, x=args.x, group_by=args.group_by, metrics=args.metrics, spread=args.spread,
                         common_range=not args.partial, hold_last=args.hold_last)
    except (FileNotFoundError, ValueError) as err:
        print(f"daqn-plot: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=args.dpi)
    plt.close(fig)
    print(f"daqn-plot: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
