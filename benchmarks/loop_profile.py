"""Where the DAQN training loop spends its time, per frame, measured in one process.

Run: ``OMP_NUM_THREADS=1 python benchmarks/loop_profile.py [frames]`` (prints JSON). Builds the
default job (``make_env("four_rooms")`` + ``DAQNAgent`` with the default config) and runs
``frames`` collector frames, timing the pieces the collector calls (TorchRL env step with our
transforms, policy) and, after each batch, ``replay.extend``. Learner updates are timed
separately on the filled replay (batch 32). For reference the bare ``GymEnv`` step is timed too.

Times are this process's CPU time (``time.process_time``), so other processes sharing the
cores do not inflate them. The DAQN-vs-plain-DQN frames/s ratio is ``benchmarks/loop_fps.py``.
"""
from __future__ import annotations

import json
import sys
import time

import torch

__all__ = ["profile_loop"]


def _agent_config():
    from omegaconf import OmegaConf

    from daqn.config import DAQNAgentConfig

    return OmegaConf.structured(DAQNAgentConfig)


class _Timed:
    """Wraps a callable and accumulates its wall time."""

    def __init__(self, fn):
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args, **kwargs):
        start = time.process_time()
        out = self.fn(*args, **kwargs)
        self.seconds += time.process_time() - start
        self.calls += 1
        return out


def _bare_gym_step_ms(steps: int) -> float:
    from torchrl.envs import GymEnv

    import daqn.envs.gridworld  # noqa: F401  (registers the ids)

    env = GymEnv("daqn/FourRooms-v0", obs_mode="grid", categorical_action_encoding=True)
    env.set_seed(0)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, int(env.action_spec.space.n), (steps,), generator=gen)
    start = time.process_time()
    for a in actions:
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
    return 1e3 * (time.process_time() - start) / steps


def profile_loop(frames: int = 3000, updates: int = 200, frames_per_batch: int = 32, seed: int = 0) -> dict:
    """Milliseconds per frame of each part of the default DAQN loop (Four Rooms, grid obs).

    Args:
        frames: collector frames timed.
        updates: learner updates timed (on the replay filled by those frames).
        frames_per_batch: collector batch size (the default config's 32).
        seed: env / agent seed.

    Returns:
        a dict of ms per frame: ``env_step`` (TorchRL step_and_maybe_reset with the info reader
        and both transforms), ``policy``, ``collector_overhead`` (the rest of the collector),
        ``replay_extend``, ``learner_update_per_frame`` (an update every 4 frames), their sum
        ``total``, plus ``learner_update_ms`` (one update), ``bare_gym_step`` and ``frames_per_s``.

    Example:
        >>> profile_loop(frames=320, updates=10)["env_step"] > 0  # doctest: +SKIP
        True
    """
    from daqn.agents.daqn_agent import DAQNAgent
    from daqn.envs.factory import make_env

    torch.manual_seed(seed)
    cfg = _agent_config()
    env = make_env("four_rooms", seed=seed)
    agent = DAQNAgent(env, "cpu", seed, planner=cfg.planner, network=cfg.network, replay=cfg.replay,
                      optim=cfg.optim, learner=cfg.learner)
    collector = agent.make_collector(env, frames_per_batch=frames_per_batch, total_frames=frames)
    step = _Timed(env.step_and_maybe_reset)
    env.step_and_maybe_reset = step
    policy = _Timed(collector.policy)
    collector.policy = policy
    extend = _Timed(agent.replay.extend)
    collected, collect_s = 0, 0.0
    iterator = iter(collector)
    while True:
        start = time.process_time()
        batch = next(iterator, None)
        collect_s += time.process_time() - start
        if batch is None:
            break
        collected += batch.numel()
        extend(batch)
    learner = agent.learner
    learner._run_updates(agent.replay, 5)  # warm-up (optimizer state allocation)
    start = time.process_time()
    learner._run_updates(agent.replay, updates)
    update_ms = 1e3 * (time.process_time() - start) / updates
    per_frame = {
        "env_step": 1e3 * step.seconds / collected,
        "policy": 1e3 * policy.seconds / collected,
        "collector_overhead": 1e3 * (collect_s - step.seconds - policy.seconds) / collected,
        "replay_extend": 1e3 * extend.seconds / collected,
        "learner_update_per_frame": update_ms / learner.update_every,
    }
    total = sum(per_frame.values())
    out = {k: round(v, 4) for k, v in per_frame.items()}
    out.update(total=round(total, 4), frames_per_s=round(1e3 / total, 1), learner_update_ms=round(update_ms, 4),
               bare_gym_step=round(_bare_gym_step_ms(min(frames, 2000)), 4), frames=collected,
               num_heads=agent.qnet.num_heads, threads=torch.get_num_threads())
    collector.shutdown()
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    profile_loop(int(sys.argv[1]) if len(sys.argv) > 1 else 3000)
