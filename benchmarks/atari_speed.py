"""Frames per second of raw ALE Montezuma's Revenge vs the preprocessed TorchRL env.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/atari_speed.py [seconds]`` prints JSON.
The TorchRL number counts emulated frames (4 per agent step), so the ratio is the
fraction of the raw emulator speed that survives the preprocessing + abstraction.
"""
from __future__ import annotations

import json
import sys
import time


def ale_stepper():
    """A bare ALE Montezuma's Revenge at frame skip 1 (the per-frame cost every Atari run pays):
    returns ``step(n)``, which emulates n frames, restarting the game when it ends."""
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    env = gym.make("ALE/MontezumaRevenge-v5", frameskip=1, repeat_action_probability=0.0)
    env.reset(seed=0)
    ale, actions = env.unwrapped.ale, env.unwrapped._action_set

    def step(n: int) -> None:
        for i in range(n):
            ale.act(actions[i % len(actions)])
            if ale.game_over():
                ale.reset_game()

    return step


def _raw_ale_fps(seconds: float) -> float:
    step = ale_stepper()
    frames, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step(100)
        frames += 100
    return frames / (time.perf_counter() - start)


def _torchrl_fps(seconds: float) -> float:
    import torch

    from daqn.envs.atari import make_atari_env

    env = make_atari_env("montezuma", seed=0)
    n_actions = env.action_spec.space.n
    td = env.reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        td["action"] = torch.tensor(steps % n_actions)
        td = env.step(td)
        td = env.step_mdp(td)
        if bool(td["done"]):
            td = env.reset()
        steps += 1
    return 4 * steps / (time.perf_counter() - start)


def measure_atari_speed(seconds: float = 3.0) -> dict:
    """Measure both speeds for ``seconds`` each; returns frames/s and their ratio."""
    raw = _raw_ale_fps(seconds)
    env = _torchrl_fps(seconds)
    return {"raw_ale_frames_per_s": round(raw, 1), "torchrl_env_frames_per_s": round(env, 1),
            "torchrl_agent_steps_per_s": round(env / 4, 1), "ratio": round(env / raw, 3),
            "seconds": seconds}


if __name__ == "__main__":
    print(json.dumps(measure_atari_speed(float(sys.argv[1]) if len(sys.argv) > 1 else 3.0)))
