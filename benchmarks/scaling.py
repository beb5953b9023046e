"""Scale-out measurements of the DAQN loop: batched envs (``collector.num_envs``) and memory.

* :func:`measure_num_envs_fps`: frames/s of the DAQN loop on ``make_env("four_rooms")`` with one
  env, and with ``num_envs=2`` as a ``SerialEnv`` and a ``ParallelEnv`` (worker processes).
  All three loops live in this process and run in alternating rounds, timed by wall clock
  (the parallel workers' CPU time is not this process's); ratios are against ``num_envs=1``.
* :func:`measure_memory`: resident memory (``VmRSS``/``VmHWM`` from ``/proc/self/status``, else
  ``getrusage``) after ``frames`` frames of the DAQN loop with the replay at its capacity
  (capacity = half the frames by default, so it has wrapped), plus the replay's own bytes and
  the planner's table sizes.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.scaling [memory FRAMES | num_envs]`` (prints
JSON as the last line). ``benchmarks.run`` runs the memory figure in a fresh process so that the
RSS is the loop's alone, not what earlier sections left behind.
"""
from __future__ import annotations

import gc
import json
import resource
import statistics
import sys
import time

import torch

from benchmarks.loop_fps import OPTION_SLACK, DAQNLoop

__all__ = ["measure_num_envs_fps", "measure_memory", "rss_bytes"]


def rss_bytes() -> dict:
    """Current and peak resident set size of this process in bytes."""
    out = {}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("VmRSS", "VmHWM"):
                    out[key] = int(value.split()[0]) * 1024
    except OSError:
        pass
    if "VmHWM" not in out:  # ru_maxrss is KiB on Linux
        out["VmHWM"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    out.setdefault("VmRSS", out["VmHWM"])
    return {"rss": out["VmRSS"], "peak_rss": out["VmHWM"]}


def measure_num_envs_fps(round_frames: int = 2_000, rounds: int = 3, learning_starts: int = 1_000,
                         warmup_frames: int | None = None, parallel: bool = True, seed: int = 0) -> dict:
    """Frames/s of the DAQN loop with 1 env vs 2 envs (serial, and parallel when ``parallel``).

    A configuration that fails to build or run is listed under ``errors`` (with the exception
    text) instead of ``fps``; only a failing ``num_envs=1`` baseline raises.

    Example:
        >>> out = measure_num_envs_fps(round_frames=64, rounds=1, learning_starts=32, warmup_frames=64)
        >>> sorted([*out["fps"], *out["errors"]])
        ['num_envs_1', 'num_envs_2_parallel', 'num_envs_2_serial']
    """
    if round_frames < 32 or rounds < 1:
        raise ValueError(f"measure_num_envs_fps: need round_frames >= 32 and rounds >= 1, got "
                         f"round_frames={round_frames}, rounds={rounds}")
    warmup = learning_starts + OPTION_SLACK if warmup_frames is None else int(warmup_frames)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as daqn-train does
    configs = {"num_envs_1": {}, "num_envs_2_serial": {"num_envs": 2, "parallel": False}}
    if parallel:
        configs["num_envs_2_parallel"] = {"num_envs": 2, "parallel": True}
    loops, errors = {}, {}
    try:
        for name, kwargs in configs.items():
            try:  # a config that cannot be built is reported, not fatal for the others
                loop = DAQNLoop(seed, learning_starts, **kwargs)
                loop.run(warmup)
            except Exception as err:  # noqa: BLE001
                errors[name] = f"{type(err).__name__}: {err}"
                continue
            loops[name] = loop
        if "num_envs_1" not in loops:
            raise RuntimeError(f"measure_num_envs_fps: the num_envs=1 baseline failed: {errors['num_envs_1']}")
        fps = {name: [] for name in loops}
        for _ in range(rounds):
            for name, loop in loops.items():
                start = time.perf_counter()
                done = loop.run(round_frames)
                fps[name].append(done / max(time.perf_counter() - start, 1e-9))
    finally:
        for loop in loops.values():
            loop.close()
    median = {name: round(statistics.median(v), 1) for name, v in fps.items()}
    base = median["num_envs_1"]
    return {
        "fps": median, "errors": errors,
        "ratio_over_num_envs_1": {name: round(v / base, 3) for name, v in median.items() if name != "num_envs_1"},
        "round_frames": round_frames, "rounds": rounds, "warmup_frames": warmup,
        "basis": "median wall-clock frames/s per round, rounds alternating between configs",
        "env": "four_rooms", "cpu_count": _cpu_count(),
    }


def measure_memory(frames: int = 20_000, capacity: int | None = None, learning_starts: int = 1_000,
                   seed: int = 0) -> dict:
    """RSS after ``frames`` frames of the DAQN loop with a full replay, and what it holds.

    Args:
        frames: frames to run (the issue's full figure is 200,000).
        capacity: replay capacity (default ``frames // 2``, so the replay is full and has wrapped).

    Example:
        >>> measure_memory(frames=512, learning_starts=64)["replay"]["full"]
        True
    """
    capacity = max(frames // 2, 1) if capacity is None else int(capacity)
    if frames < 32 or capacity < 1:
        raise ValueError(f"measure_memory: need frames >= 32 and capacity >= 1, got frames={frames}, "
                         f"capacity={capacity}")
    torch.set_num_threads(1)
    gc.collect()
    before = rss_bytes()
    loop = DAQNLoop(seed, learning_starts=min(learning_starts, capacity), capacity=capacity)
    built = rss_bytes()
    start = time.perf_counter()
    try:
        loop.run(frames)
        seconds = time.perf_counter() - start
        gc.collect()
        after = rss_bytes()
        replay, planner = loop.agent.replay, loop.agent.planner
        model = planner.model
        stats = planner.stats()
        out = {
            "frames": loop.frames,
            "rss_mb": round(after["rss"] / 2**20, 1),
            "peak_rss_mb": round(after["peak_rss"] / 2**20, 1),
            "rss_before_build_mb": round(before["rss"] / 2**20, 1),
            "rss_after_build_mb": round(built["rss"] / 2**20, 1),
            "rss_growth_mb": round((after["rss"] - built["rss"]) / 2**20, 1),
            "replay": {"capacity": capacity, "stored": len(replay), "full": len(replay) >= capacity,
                       "bytes": int(replay.nbytes()), "mb": round(replay.nbytes() / 2**20, 2)},
            "planner": {"states": int(model.num_states), "options": int(model.num_options),
                        "pairs": len(model.pair_state), "entries": len(model.entry_pair),
                        "l1_states": stats["l1_states"], "l1_options": stats["l1_options"]},
            "l0_heads": int(loop.agent.qnet.num_heads),
            "updates": int(loop.num_updates),
            "fps_wall": round(loop.frames / max(seconds, 1e-9), 1),
            "env": "four_rooms",
        }
    finally:
        loop.close()
    return out


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _main(argv: list[str]) -> dict:
    """``[memory FRAMES [LEARNING_STARTS]]`` or ``num_envs``; no argument: both (memory 20k)."""
    what = argv[0] if argv else "both"
    if what == "memory":
        nums = [int(a) for a in argv[1:3]]
        kwargs = dict(zip(("frames", "learning_starts"), nums))
        return measure_memory(**kwargs)
    if what == "num_envs":
        return measure_num_envs_fps()
    if what == "both":
        return {"num_envs": measure_num_envs_fps(), "memory": measure_memory()}
    raise SystemExit(f"usage: python -m benchmarks.scaling [memory FRAMES [LEARNING_STARTS] | num_envs], got {argv}")


if __name__ == "__main__":  # the guard also keeps ParallelEnv workers (spawn) from re-running this
    print(json.dumps(_main(sys.argv[1:])))
