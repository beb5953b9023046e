"""Cost of one L0 optimizer step late in a run: per-tensor vs fused Adam, denormals kept vs flushed.

Late in a long CPU run much of Adam's state is exactly zero (inputs that never fire, heads not in
the batch) or has decayed into subnormal floats (weights that rarely see a gradient), and x86
cores handle subnormals about ten times slower. This times ``optimizer.step()`` over the
parameters one update of a Toy MR DAQN network touches (trunk + the heads in use) with such a
state, for each (kernel, flush) setting, alternating rounds in one process; ratios are against
the per-tensor kernel with denormals kept (the project before 2026-12-15).

The state is either read from a real checkpoint (``--checkpoint RUN_DIR/checkpoint.pt``, Adam
runs only) or synthesised with the fractions measured in the Toy MR run at 445k frames (see
``SYNTHETIC``).

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.optimizer_step [--checkpoint PATH]`` (JSON).
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

#: (shape, fraction of exp_avg_sq exactly zero, fraction subnormal) per parameter of the Toy MR
#: network at 445k frames, 81 heads in use (checkpoint of seed 0, 2026-12-15)
SYNTHETIC = (
    ((81, 4, 256), 0.31, 0.08), ((81, 4), 0.01, 0.0),  # heads in use
    ((256, 726), 0.76, 0.19), ((256,), 0.06, 0.71),  # first trunk layer
    ((256, 256), 0.25, 0.61), ((256,), 0.0, 0.04),  # second trunk layer
)
SETTINGS = (("per_tensor", False), ("per_tensor", True), ("fused", False), ("fused", True))


def synthetic_state(seed: int = 0) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """(param, exp_avg, exp_avg_sq) with the zero / subnormal fractions of :data:`SYNTHETIC`."""
    # subnormals are written as bit patterns: a float conversion would flush them to zero in a
    # thread that flushes denormals
    g = torch.Generator().manual_seed(seed)
    out = []
    for shape, zero, subnormal in SYNTHETIC:
        u = torch.rand(shape, generator=g)
        sq = torch.rand(shape, generator=g) * 1e-8 + 1e-12
        avg = torch.randn(shape, generator=g) * 1e-5
        tiny = (u >= zero) & (u < zero + subnormal)
        sq.view(torch.int32)[tiny] = 71_362  # 1e-40
        avg.view(torch.int32)[tiny] = 7_136  # 1e-41
        sq[u < zero] = 0.0
        avg[u < zero] = 0.0
        out.append((torch.randn(shape, generator=g) * 0.05, avg, sq))
    return out


def checkpoint_state(path: str) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """The Adam state of a ``daqn-train`` checkpoint, heads narrowed to the ones in use."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    learner = ckpt["agent"]["learner"]
    heads = learner["num_heads"][0]
    out = []
    for entry in learner["optimizer"]["state"].values():
        if "exp_avg_sq" not in entry:
            raise ValueError(f"{path}: not an Adam checkpoint (state keys {sorted(entry)})")
        avg, sq = entry["exp_avg"], entry["exp_avg_sq"]
        if sq.ndim and sq.shape[0] == 300:  # stacked heads: the learner steps the rows in use
            avg, sq = avg[:heads], sq[:heads]
        out.append((torch.randn(sq.shape) * 0.05, avg.clone(), sq.clone()))
    return out


def _optimizer(state, fused: bool, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    params = []
    for value, avg, sq in state:
        p = torch.nn.Parameter(value.clone())
        p.grad = torch.where(sq > 1e-30, torch.randn(p.shape, generator=g) * 1e-4, torch.zeros(p.shape))
        params.append(p)
    opt = torch.optim.Adam(params, lr=1e-3, eps=1e-4, fused=fused, foreach=None if fused else False)
    for p, (_, avg, sq) in zip(params, state):
        opt.state[p] = {"step": torch.tensor(100_000.0), "exp_avg": avg.clone(), "exp_avg_sq": sq.clone()}
    return opt


def measure(state, steps: int = 20, rounds: int = 5) -> dict:
    """Median ms per step of each setting over alternating rounds (fresh state copy each round)."""
    times = {f"{kernel}_flush_{flush}": [] for kernel, flush in SETTINGS}
    try:
        for _ in range(rounds):
            for kernel, flush in SETTINGS:
                torch.set_flush_denormal(flush)
                opt = _optimizer(state, fused=kernel == "fused")
                opt.step()  # warm-up
                start = time.process_time()
                for _ in range(steps):
                    opt.step()
                times[f"{kernel}_flush_{flush}"].append((time.process_time() - start) / steps * 1e3)
    finally:
        torch.set_flush_denormal(False)  # torch's default
    ms = {k: statistics.median(v) for k, v in times.items()}
    base = ms["per_tensor_flush_False"]
    return {"ms_per_step": ms, "ratio_over_per_tensor_unflushed": {k: v / base for k, v in ms.items()},
            "parameters": sum(v.numel() for v, _, _ in state), "steps": steps, "rounds": rounds}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", default=None, help="daqn-train checkpoint.pt of an Adam run")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    state = checkpoint_state(args.checkpoint) if args.checkpoint else synthetic_state()
    out = {"state": args.checkpoint or "synthetic", **measure(state, args.steps, args.rounds)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
