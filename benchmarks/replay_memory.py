"""Replay memory per 84x84, frame-stack-4 transition, counted from the actual storage tensors.

Why: the paper's L0 uses a 1M-transition replay; storing stacks and next stacks would need 8
frames (56 KB) per transition. OptionReplayBuffer stores each frame once; target <= 7,200 B.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/replay_memory.py``
"""
from __future__ import annotations

import json
import time

import torch
from tensordict import TensorDict

from daqn.agents.replay import OptionReplayBuffer

__all__ = ["measure_replay_bytes"]


def _atari_like_batch(start: int, T: int, episode_len: int, gen: torch.Generator) -> TensorDict:
    """T steps of one env: [4,84,84] stacked observations, options of 50 steps, episodes of episode_len."""
    frames = torch.randint(0, 256, (T + 4, 84, 84), dtype=torch.uint8, generator=gen)
    t = torch.arange(start, start + T)
    idx = torch.arange(T).unsqueeze(1) + torch.arange(4)
    obs = frames[idx]
    nxt = frames[idx + 1]
    done = ((t + 1) % episode_len == 0).unsqueeze(-1)
    return TensorDict({
        "observation": obs,
        "action": torch.randint(0, 18, (T,), generator=gen),
        "head": (t // 50) % 7,
        "next": {
            "observation": nxt,
            "option_reward": torch.zeros(T, 1),
            "option_done": ((t + 1) % 50 == 0).unsqueeze(-1) | done,
            "option_truncated": torch.zeros(T, 1, dtype=torch.bool),
            "reward": torch.zeros(T, 1),
            "done": done,
            "terminated": done,
            "truncated": torch.zeros(T, 1, dtype=torch.bool),
        },
    }, [T])


def measure_replay_bytes(num: int = 20_000, episode_len: int = 1_000, chunk: int = 500) -> dict:
    """Fill a capacity-``num`` buffer with ``num`` transitions; report storage bytes per transition.

    ``replay_bytes_per_transition`` = bytes of all storage tensors / capacity (buffer full).
    """
    rb = OptionReplayBuffer(capacity=num, obs_shape=(84, 84), frame_stack=4, seed=0)
    gen = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    written = 0
    while len(rb) < num:
        rb.extend(_atari_like_batch(written, chunk, episode_len, gen))
        written += chunk
    fill_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(20):
        rb.sample(32)
    sample_ms = (time.perf_counter() - t0) / 20 * 1e3
    total = rb.nbytes()
    naive = 2 * 4 * 84 * 84
    return {
        "capacity": num,
        "stored_transitions": len(rb),
        "storage_bytes": total,
        "replay_bytes_per_transition": total / num,
        "naive_bytes_per_transition": naive,
        "fill_seconds": round(fill_s, 3),
        "sample32_ms": round(sample_ms, 3),
    }


if __name__ == "__main__":
    print(json.dumps(measure_replay_bytes(), indent=2))
