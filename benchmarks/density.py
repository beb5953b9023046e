"""Cost of one pseudo-count bonus (density update + bonus) on a 42x42, 8-level frame.

Run: ``OMP_NUM_THREADS=1 python benchmarks/density.py`` (prints JSON).
"""

from __future__ import annotations

import json
import time

import numpy as np

from daqn.agents.pseudocount import PixelDensityModel, PseudoCounter


def measure_density_update_us(frames: int = 2000, seed: int = 0) -> dict:
    """Microseconds per `PseudoCounter.bonus` (log rho, update, log rho', bonus) of a 42x42 frame.

    Frames are a fixed random background with a moving 4x3 sprite (so node tables fill up
    like on a game screen). ``density_update_us`` is this process's CPU time per frame, median
    over 5 blocks: on a shared machine wall time also counts the time other processes hold
    the core (reported as ``density_update_wall_us``). Also reports the fastest block.
    """
    if frames < 5:
        raise ValueError(f"measure_density_update_us: frames must be >= 5, got {frames}")
    rng = np.random.default_rng(seed)
    background = rng.integers(0, 3, size=(42, 42))
    sequence = []
    for i in range(64):
        frame = background.copy()
        y, x = 2 + (i * 5) % 36, 2 + (i * 7) % 37
        frame[y : y + 4, x : x + 3] = 7
        sequence.append(frame)
    counter = PseudoCounter(PixelDensityModel((42, 42), levels=8))
    for frame in sequence:  # warm-up
        counter.bonus(frame)
    block = frames // 5
    cpu_us, wall_us = [], []
    for b in range(5):
        cpu_start, wall_start = time.process_time(), time.perf_counter()
        for i in range(block):
            counter.bonus(sequence[(b * block + i) % len(sequence)])
        cpu_us.append((time.process_time() - cpu_start) / block * 1e6)
        wall_us.append((time.perf_counter() - wall_start) / block * 1e6)
    return {
        "density_update_us": float(np.median(cpu_us)),
        "density_update_us_min": float(min(cpu_us)),
        "density_update_wall_us": float(np.median(wall_us)),
        "frames": block * 5,
        "model_bytes": counter.model.nbytes,
    }


if __name__ == "__main__":
    print(json.dumps(measure_density_update_us()))
