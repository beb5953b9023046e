"""Cost of one pseudo-count bonus (density update + bonus) on a 42x42, 8-level frame.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.density`` (prints JSON).
"""

from __future__ import annotations

import json
import time

import numpy as np

from benchmarks.atari_speed import ale_stepper
from daqn.agents.pseudocount import PixelDensityModel, PseudoCounter


def measure_density_update_us(frames: int = 2000, seed: int = 0, ale_frames: int = 0) -> dict:
    """Microseconds per `PseudoCounter.bonus` (log rho, update, log rho', bonus) of a 42x42 frame.

    Frames are a fixed random background with a moving 4x3 sprite (so node tables fill up
    like on a game screen). ``density_update_us`` is this process's CPU time per frame, median
    over 5 blocks: on a shared machine wall time also counts the time other processes hold
    the core (reported as ``density_update_wall_us``). Also reports the fastest block.
    With ``ale_frames > 0`` each block is followed by that many raw ALE frames, and
    ``density_over_raw_ale_frame`` is the median of the per-block ratios: both sides are timed
    under the same load, so the ratio holds where the absolute figure drifts. Its ``_min`` is
    the least disturbed block's: the memory-bound density tables suffer more than the emulator
    when other processes share the caches (a CI run beside two trainings measured a median of 12
    where about 5 is usual).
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
    ale_step = ale_stepper() if ale_frames > 0 else None
    if ale_step is not None:
        ale_step(ale_frames)  # warm-up
    block = frames // 5
    cpu_us, wall_us, ratios = [], [], []
    for b in range(5):
        cpu_start, wall_start = time.process_time(), time.perf_counter()
        for i in range(block):
            counter.bonus(sequence[(b * block + i) % len(sequence)])
        cpu_us.append((time.process_time() - cpu_start) / block * 1e6)
        wall_us.append((time.perf_counter() - wall_start) / block * 1e6)
        if ale_step is not None:
            ale_start = time.process_time()
            ale_step(ale_frames)
            ratios.append(cpu_us[-1] / ((time.process_time() - ale_start) / ale_frames * 1e6))
    out = {
        "density_update_us": float(np.median(cpu_us)),
        "density_update_us_min": float(min(cpu_us)),
        "density_update_wall_us": float(np.median(wall_us)),
        "frames": block * 5,
        "model_bytes": counter.model.nbytes,
    }
    if ratios:
        out["density_over_raw_ale_frame"] = float(np.median(ratios))
        out["density_over_raw_ale_frame_min"] = float(min(ratios))
        out["ale_frames_per_block"] = ale_frames
    return out


if __name__ == "__main__":
    print(json.dumps(measure_density_update_us()))
