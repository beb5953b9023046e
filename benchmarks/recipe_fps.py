"""Frames per second of the project's recipe against the paper's constants, in one process.

Why: the recipe issue asks that ``agent=daqn`` costs at most 10% over ``agent=daqn_paper``
(ratio >= 0.9). Both agents are built from the Hydra configs exactly as ``daqn-train`` builds
them, on single-life Toy MR (the original map when ``../shared`` holds it, else the project's),
and trained in alternating rounds after the same warm-up past both learning starts, so slow
phases of a shared machine hit both alike. Each round is timed by this process's CPU time (the
robust figure on a shared machine) and by wall clock; the ratio of the medians is reported.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.recipe_fps [round_frames] [rounds]``
(prints JSON; ``--recipe`` overrides go after ``--``, e.g. ``-- agent.relabel_fraction=0``).
"""
from __future__ import annotations

import json
import statistics
import sys

import torch

from benchmarks.loop_fps import DAQNLoop, _round
from benchmarks.sample_efficiency import ORIGINAL_MAPS

__all__ = ["AgentLoop", "measure_recipe_fps"]


def toy_mr_overrides() -> list[str]:
    """Single-life Toy MR on the original map when it is there (the ablation's setting)."""
    overrides = ["env=toy_mr", "env.lives=1"]
    if (ORIGINAL_MAPS / "full_mr_map.txt").exists():
        overrides += [f"env.map_file={ORIGINAL_MAPS / 'full_mr_map.txt'}",
                      f"env.sector_file={ORIGINAL_MAPS / 'full_mr_map_abs.txt'}"]
    return overrides


class AgentLoop(DAQNLoop):
    """One agent's ``daqn-train`` loop body (collect, store, update), built from the Hydra config."""

    def __init__(self, name: str, overrides: list[str], seed: int = 0):
        from hydra import compose, initialize_config_dir
        from hydra.utils import instantiate

        from daqn.train import CONF_DIR, build_envs

        with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
            cfg = compose("config", overrides=[*overrides, f"seed={seed}"])
        self.name, self.cfg = name, cfg
        self.env, eval_env = build_envs(cfg)
        eval_env.close()
        self.agent = instantiate(cfg.agent, env=self.env, device="cpu", seed=seed, _recursive_=False)
        self.collector = self.agent.make_collector(self.env, frames_per_batch=cfg.collector.frames_per_batch,
                                                   total_frames=-1)
        self._batches = iter(self.collector)
        self.frames = 0

    @property
    def learning_starts(self) -> int:
        return int(self.cfg.agent.learner.learning_starts)


def measure_recipe_fps(round_frames: int = 2_000, rounds: int = 4, recipe_extra: tuple[str, ...] = (),
                       common: tuple[str, ...] = (), seed: int = 0) -> dict:
    """Frames per CPU second of ``agent=daqn`` (the recipe, with its components) over ``agent=daqn_paper``.

    Args:
        recipe_extra: overrides of the recipe only (e.g. a component left out).
        common: overrides of both agents (e.g. a smaller replay for a quick check).
    """
    if round_frames < 1 or rounds < 1:
        raise ValueError(f"measure_recipe_fps: need round_frames >= 1 and rounds >= 1, got {round_frames}, {rounds}")
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as daqn-train does
    env = toy_mr_overrides()
    recipe = ["agent=daqn", *recipe_extra]
    loops = [AgentLoop("daqn_paper", [*env, "agent=daqn_paper", *common], seed),
             AgentLoop("daqn", [*env, *recipe, *common], seed)]
    try:
        warmup = max(loop.learning_starts for loop in loops) + 1_000  # options must end before replay counts them
        for loop in loops:
            loop.run(warmup)
        cpus = {loop.name: [] for loop in loops}
        walls = {loop.name: [] for loop in loops}
        updates0 = {loop.name: loop.num_updates for loop in loops}
        for _ in range(rounds):
            for loop in loops:
                wall, cpu, _ = _round(loop, round_frames)
                walls[loop.name].append(wall)
                cpus[loop.name].append(cpu)
        updates = {loop.name: loop.num_updates - updates0[loop.name] for loop in loops}
    finally:
        for loop in loops:
            loop.close()
    med = {name: statistics.median(v) for name, v in cpus.items()}
    med_wall = {name: statistics.median(v) for name, v in walls.items()}
    return {
        "fps_ratio_daqn_over_paper": round(med["daqn"] / med["daqn_paper"], 3),
        "fps_ratio_daqn_over_paper_wall": round(med_wall["daqn"] / med_wall["daqn_paper"], 3),
        "daqn_fps_cpu": round(med["daqn"], 1), "daqn_paper_fps_cpu": round(med["daqn_paper"], 1),
        "round_ratios_cpu": [round(a / b, 3) for a, b in zip(cpus["daqn"], cpus["daqn_paper"])],
        "timed_updates": updates, "rounds": rounds, "round_frames": round_frames, "warmup_frames": warmup,
        "env_overrides": env, "recipe": recipe, "common": list(common), "target": 0.9,
    }


if __name__ == "__main__":
    argv = sys.argv[1:]
    extra = tuple(argv[argv.index("--") + 1:]) if "--" in argv else ()
    positional = [int(a) for a in (argv[:argv.index("--")] if "--" in argv else argv)[:2]]
    print(json.dumps(measure_recipe_fps(*positional, recipe_extra=extra), indent=2))
