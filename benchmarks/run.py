"""The benchmark suite: every figure of the "Benchmarks and results" issue in one JSON object.

Each speed figure is measured against a baseline run in the same process and reported as a
ratio beside the absolute rate (the machine is shared, so only same-process ratios compare
across runs):

* ``env_steps_per_s``: grid-world steps/s (Toy MR, Four Rooms; grid and pixels) and the raw
  ALE Montezuma's Revenge emulator at frame skip 1 (the reference for an Atari step's cost).
* ``loop_fps_ratio_daqn_over_dqn``: the full DAQN loop over a plain TorchRL DQN loop
  (``benchmarks.loop_fps``); target >= 0.9.
* ``replan_ms``: median replanning time at 100 / 1,000 / 5,000 abstract states; target <= 5 ms
  at 1,000; growth against 100 states.
* ``replay_bytes_per_transition`` for 84x84 stack-4 transitions; target <= 7,200 B.
* ``density_update_us`` for the pseudo-count model on a 42x42 frame.
* ``num_envs_fps`` (1 vs 2 envs, serial and parallel) and ``memory`` (RSS after N frames of
  the DAQN loop, replay full; N = 200k in full mode, 20k with ``--quick``).

A section that fails is reported as ``{"error": ...}`` and the others still run.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.run --quick`` (under 10 minutes on 2 CPU
cores); the JSON object is the last line of stdout (``--out FILE`` also writes it to a file).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
import traceback

SECTIONS = ("env", "loop", "replan", "replay", "density", "num_envs", "memory")

#: measurement sizes per mode; the quick ones fit 10 minutes on 2 shared CPU cores
SIZES = {
    "quick": {
        "env_seconds": 1.0, "atari_seconds": 2.0,
        "loop": {"round_frames": 2_000, "rounds": 4, "learning_starts": 1_000},
        "replan": {"updates": 30}, "replay": {"num": 10_000}, "density": {"frames": 1_000},
        "num_envs": {"round_frames": 1_000, "rounds": 2, "learning_starts": 1_000},
        "memory": {"frames": 20_000, "learning_starts": 1_000},
    },
    "full": {
        "env_seconds": 3.0, "atari_seconds": 5.0,
        "loop": {"round_frames": 5_000, "rounds": 6, "learning_starts": 5_000},
        "replan": {"updates": 100}, "replay": {"num": 50_000}, "density": {"frames": 5_000},
        "num_envs": {"round_frames": 3_000, "rounds": 3, "learning_starts": 5_000},
        "memory": {"frames": 200_000, "learning_starts": 5_000},
    },
}

REPLAY_TARGET_BYTES = 7_200
REPLAN_TARGET_MS = 5.0


def machine_info() -> dict:
    """Where the numbers come from: CPU model, core counts, Python and library versions."""
    import torch

    info = {"nproc": os.cpu_count(), "usable_cores": len(os.sched_getaffinity(0))
            if hasattr(os, "sched_getaffinity") else os.cpu_count(),
            "platform": platform.platform(), "python": platform.python_version(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    try:
        import torchrl

        info["torchrl"] = torchrl.__version__
    except ImportError:
        pass
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in lscpu.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core"):
                info[key.strip()] = value.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return info


# ------------------------------------------------------------------------------- sections
def env_section(sizes: dict) -> dict:
    from benchmarks.atari_speed import measure_atari_speed
    from benchmarks.env_speed import measure_env_speed

    atari = measure_atari_speed(sizes["atari_seconds"])
    grid = measure_env_speed(sizes["env_seconds"])
    raw = atari["raw_ale_frames_per_s"]
    rates = {k: v for k, v in grid.items() if k != "targets"}
    rates["raw_ale_montezuma_frameskip1"] = raw
    rates["torchrl_montezuma_frames_per_s"] = atari["torchrl_env_frames_per_s"]
    return {
        "env_steps_per_s": rates,
        "env_ratio_over_raw_ale": {k: round(v / raw, 3) for k, v in rates.items()
                                   if k != "raw_ale_montezuma_frameskip1"},
        "env_targets": grid["targets"],
    }


def loop_section(sizes: dict) -> dict:
    from benchmarks.loop_fps import measure_loop_fps

    out = measure_loop_fps(**sizes["loop"])
    return {"loop_fps_ratio_daqn_over_dqn": out["loop_fps_ratio_daqn_over_dqn"], "loop_fps": out}


def replan_section(sizes: dict) -> dict:
    from benchmarks.replan import measure_replan_ms

    detail = measure_replan_ms(sizes=(100, 1000, 5000), **sizes["replan"])
    medians = {k: v["median_replan_ms"] for k, v in detail.items()}
    base = medians.get("100")
    local = measure_replan_ms(sizes=(100, 1000), explore_scope="local", **sizes["replan"])
    local_medians = {k: v["median_replan_ms"] for k, v in local.items()}
    return {
        "replan_ms": medians,
        "replan_growth_over_100": {k: round(v / base, 2) for k, v in medians.items()} if base else None,
        "replan_target_ms_at_1000": REPLAN_TARGET_MS,
        # agent.planner.explore_scope=local: shared-budget grouping and renewal check on every replan
        "replan_ms_local": local_medians,
        "replan_local_over_state": {k: round(v / medians[k], 2) for k, v in local_medians.items() if medians.get(k)},
        "replan_detail": detail,
    }


def replay_section(sizes: dict) -> dict:
    from benchmarks.replay_memory import measure_replay_bytes

    out = measure_replay_bytes(**sizes["replay"])
    per = out["replay_bytes_per_transition"]
    return {"replay_bytes_per_transition": per,
            "replay_ratio_over_naive": round(per / out["naive_bytes_per_transition"], 4),
            "replay_target_bytes": REPLAY_TARGET_BYTES, "replay_detail": out}


def density_section(sizes: dict) -> dict:
    from benchmarks.density import measure_density_update_us

    out = measure_density_update_us(**{"ale_frames": 2_000, **sizes["density"]})
    return {"density_update_us": out["density_update_us"],
            "density_over_raw_ale_frame": round(out["density_over_raw_ale_frame"], 3),
            "density_detail": out}


def num_envs_section(sizes: dict) -> dict:
    from benchmarks.scaling import measure_num_envs_fps

    return {"num_envs_fps": measure_num_envs_fps(**sizes["num_envs"])}


def memory_section(sizes: dict) -> dict:
    """RSS of the DAQN loop measured in a fresh interpreter (earlier sections would inflate it)."""
    mem = sizes["memory"]
    cmd = [sys.executable, "-m", "benchmarks.scaling", "memory", str(mem["frames"]),
           str(mem.get("learning_starts", 1_000))]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root, env=env)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"memory subprocess {' '.join(cmd)} failed (rc={proc.returncode}): "
                           f"{proc.stderr.strip().splitlines()[-1:] or proc.stdout[-500:]}")
    return {"memory": {**json.loads(lines[-1]), "measured_in": "fresh subprocess"}}


RUNNERS = {"env": env_section, "loop": loop_section, "replan": replan_section, "replay": replay_section,
           "density": density_section, "num_envs": num_envs_section, "memory": memory_section}


def run_suite(quick: bool = True, sections=SECTIONS, sizes: dict | None = None) -> dict:
    """Run ``sections`` and merge their results; failures are recorded, not raised.

    Args:
        quick: quick sizes (20k-frame memory run) or full ones (200k frames).
        sections: subset of :data:`SECTIONS`.
        sizes: override the size table (tests use tiny sizes).
    """
    unknown = [s for s in sections if s not in RUNNERS]
    if unknown:
        raise ValueError(f"run_suite: unknown sections {unknown}; choose from {', '.join(SECTIONS)}")
    mode = "quick" if quick else "full"
    sizes = sizes or SIZES[mode]
    result = {"mode": mode, "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "machine": machine_info(), "seconds": {}, "errors": {}}
    if "memory" in sections:
        result["memory_frames"] = sizes["memory"]["frames"]
    start = time.perf_counter()
    for name in sections:
        t0 = time.perf_counter()
        try:
            result.update(RUNNERS[name](sizes))
        except Exception as err:  # noqa: BLE001  (one broken section must not hide the rest)
            result["errors"][name] = f"{type(err).__name__}: {err}"
            traceback.print_exc()
        result["seconds"][name] = round(time.perf_counter() - t0, 1)
        print(f"[benchmarks.run] {name}: {result['seconds'][name]} s", file=sys.stderr, flush=True)
    result["seconds"]["total"] = round(time.perf_counter() - start, 1)
    return result


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (< 10 min on 2 CPU cores)")
    parser.add_argument("--only", default=",".join(SECTIONS),
                        help=f"comma-separated sections to run (default all: {','.join(SECTIONS)})")
    parser.add_argument("--out", default=None, help="also write the JSON object to this file")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in sections if s not in RUNNERS]
    if unknown:
        parser.error(f"--only: unknown sections {unknown}; choose from {', '.join(SECTIONS)}")
    result = run_suite(quick=args.quick, sections=sections)
    line = json.dumps(result)
    if args.out:
        with open(args.out, "w") as f:
            f.write(line + "\n")
    print(line, flush=True)
    return result


if __name__ == "__main__":
    main()
