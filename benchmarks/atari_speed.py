"""Frames per second of raw ALE Montezuma's Revenge vs the preprocessed TorchRL env, per stage.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/atari_speed.py [seconds]`` prints JSON.
The env numbers count emulated frames (4 per agent step), so ``ratio`` is the fraction of the
raw emulator speed that survives the preprocessing + abstraction: the daqn env
(``make_env("montezuma")``) stepped with ``step_and_maybe_reset`` as the collector does.

Timing: the stages run interleaved in blocks of 25 agent steps (100 raw frames), ``rounds``
rounds; each figure is this process's CPU time (``time.process_time``: on a shared machine
wall time also counts the time other processes hold the core; ``ratio_wall`` is the same
ratio on wall time) and each ratio is the median over rounds of the per-round ratio, both
sides timed under the same load. Stages
(``ms_per_agent_step``, 4 raw frames each):

* ``raw_ale``: ``ale.act`` x 4 (frame skip 1, no screen read);
* ``gym_preprocessing``: ``AtariPreprocessing.step`` (frame skip, max-pool, grayscale 84x84,
  RAM, the gymnasium ``info`` dict);
* ``torchrl_base_env``: ``daqn.envs.ale_fast.AtariEnv`` (+ frame stack, true-state tensors)
  through TorchRL's generic ``EnvBase.step_and_maybe_reset``;
* ``daqn_env``: the full env (+ abstraction, option signal), ``step_and_maybe_reset``;
* ``daqn_env_step_mdp``: the full env, ``step`` then ``step_mdp`` (the loop this benchmark
  timed before).
"""
from __future__ import annotations

import json
import statistics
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


def _raw_ale_steps():
    """Agent steps of raw ALE: 4 ``ale.act`` per step."""
    step = ale_stepper()
    return lambda n: step(4 * n)


def _gym_steps():
    from daqn.envs.atari import make_atari_gym_env, projection_for

    env = make_atari_gym_env("montezuma", stable_fn=projection_for("montezuma").is_stable)
    env.reset(seed=0)
    n_actions, count = env.action_space.n, [0]

    def run(n: int) -> None:
        i = count[0]
        for _ in range(n):
            _, _, terminated, truncated, _ = env.step(i % n_actions)
            i += 1
            if terminated or truncated:
                env.reset()
        count[0] = i

    return run


def _torchrl_steps(env, step_mdp: bool = False):
    import torch

    n_actions = env.action_spec.space.n
    actions = [torch.tensor(a) for a in range(n_actions)]
    state = {"td": env.reset(), "i": 0}

    def run(n: int) -> None:
        td, i = state["td"], state["i"]
        for _ in range(n):
            td["action"] = actions[i % n_actions]
            i += 1
            if step_mdp:
                td = env.step_mdp(env.step(td))
                if bool(td["done"]):
                    td = env.reset()
            else:
                _, td = env.step_and_maybe_reset(td)
        state["td"], state["i"] = td, i

    return run


def _interleaved(stages: dict, seconds: float, rounds: int, block: int = 25) -> tuple:
    """CPU and wall seconds per agent step of each stage, per round (stages interleaved block by block)."""
    clock, wall = time.process_time, time.perf_counter
    per_round = seconds / rounds
    for run in stages.values():  # warm-up: caches, first resets
        run(block)
    cpu_out, wall_out = {name: [] for name in stages}, {name: [] for name in stages}
    for _ in range(rounds):
        spent, spent_wall, steps = dict.fromkeys(stages, 0.0), dict.fromkeys(stages, 0.0), dict.fromkeys(stages, 0)
        while min(spent.values()) < per_round:
            for name, run in stages.items():
                start, start_wall = clock(), wall()
                run(block)
                spent[name] += clock() - start
                spent_wall[name] += wall() - start_wall
                steps[name] += block
        for name in stages:
            cpu_out[name].append(spent[name] / steps[name])
            wall_out[name].append(spent_wall[name] / steps[name])
    return cpu_out, wall_out


def _ratios(per_step: dict) -> dict:
    raw = per_step["raw_ale"]
    return {name: round(statistics.median(r / s for r, s in zip(raw, v)), 3) for name, v in per_step.items()
            if name != "raw_ale"}


def measure_atari_speed(seconds: float = 3.0, rounds: int = 10) -> dict:
    """Time raw ALE and each stage of the env path for about ``seconds`` of CPU each.

    Returns the frames/s of raw ALE and of the daqn env (4 frames per agent step), their
    ``ratio`` (median per-round ratio of the daqn env's frames/s over raw ALE's, CPU time;
    ``ratio_wall`` the same on wall time), the per-stage CPU ms per agent step (medians) and
    each stage's ratio to raw ALE.
    """
    from daqn.envs import make_env

    env = make_env("montezuma", seed=0)
    stages = {
        "raw_ale": _raw_ale_steps(),
        "gym_preprocessing": _gym_steps(),
        "torchrl_base_env": _torchrl_steps(make_env("montezuma", seed=0).base_env),
        "daqn_env": _torchrl_steps(env),
        "daqn_env_step_mdp": _torchrl_steps(make_env("montezuma", seed=0), step_mdp=True),
    }
    per_step, per_step_wall = _interleaved(stages, float(seconds), int(rounds))
    ratios, ratios_wall = _ratios(per_step), _ratios(per_step_wall)
    ms = {name: round(1e3 * statistics.median(v), 3) for name, v in per_step.items()}
    raw_fps = 4 / statistics.median(per_step["raw_ale"])
    env_fps = 4 / statistics.median(per_step["daqn_env"])
    return {"raw_ale_frames_per_s": round(raw_fps, 1), "torchrl_env_frames_per_s": round(env_fps, 1),
            "torchrl_agent_steps_per_s": round(env_fps / 4, 1), "ratio": ratios["daqn_env"],
            "ratio_wall": ratios_wall["daqn_env"], "ratio_vs_raw_ale": ratios, "ratio_vs_raw_ale_wall": ratios_wall,
            "ms_per_agent_step": ms, "target_ratio": 0.5, "clock": "process_time", "rounds": int(rounds),
            "seconds": seconds}


if __name__ == "__main__":
    print(json.dumps(measure_atari_speed(float(sys.argv[1]) if len(sys.argv) > 1 else 3.0)))
