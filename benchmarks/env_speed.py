"""Steps per second of GridWorldEnv through ``env.unwrapped.step`` (grid and pixel observations).

Run: ``OMP_NUM_THREADS=1 python benchmarks/env_speed.py`` (prints JSON). Targets: 100,000 steps/s
in grid mode and 20,000 steps/s in pixel mode, one process. Random actions on Toy MR with 5 lives
(so episodes last), resetting on termination; the first pass fills the frame caches, which is what
a long training run sees.
"""
from __future__ import annotations

import json
import time

import numpy as np

__all__ = ["measure_env_speed"]


def _steps_per_second(env_id: str, obs_mode: str, seconds: float) -> float:
    import gymnasium as gym

    import daqn  # noqa: F401  (registers the ids)

    env = gym.make(env_id, obs_mode=obs_mode, lives=5).unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 4, size=100_000).tolist()
    step, reset = env.step, env.reset
    for a in actions[:20_000]:  # warm the frame cache
        if step(a)[2]:
            reset()
    count, start = 0, time.perf_counter()
    deadline = start + seconds
    while time.perf_counter() < deadline:
        for a in actions:
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                reset()
        count += len(actions)
    return count / (time.perf_counter() - start)


def measure_env_speed(seconds: float = 2.0) -> dict:
    """Measures steps/s for grid and pixel observations on Toy MR and Four Rooms.

    Args:
        seconds: minimum measuring time per configuration.

    Example:
        >>> measure_env_speed(0.5)["toy_mr_grid"] > 0  # doctest: +SKIP
    """
    results = {}
    for name, env_id in (("toy_mr", "daqn/ToyMR-v0"), ("four_rooms", "daqn/FourRooms-v0")):
        for mode in ("grid", "pixels"):
            results[f"{name}_{mode}"] = round(_steps_per_second(env_id, mode, seconds))
    results["targets"] = {"grid": 100_000, "pixels": 20_000}
    return results


if __name__ == "__main__":
    print(json.dumps(measure_env_speed(), indent=2))
