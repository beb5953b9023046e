"""Frames per second of the full DAQN loop against a plain TorchRL DQN loop, in one process.

Why: the DAQN loop adds an outer planner collector, a multi-head policy and an option-tagged
replay to a DQN loop; the issue asks that this costs at most 10% (ratio >= 0.9). Both loops use
the same env (``make_env("four_rooms")``), trunk (``GridMLP``, hidden 256x256), batch size 32,
one update per 4 frames after the same warm-up, 32 frames per collected batch and the same
optimizer (``daqn.agents.learner.make_optimizer``, RMSProp as in DQN). The DAQN network stacks as
many heads as ``agent=daqn`` gives the env (300; 2,000 on Atari), the DQN one has one.

* DQN: ``torchrl.collectors.Collector`` + ``QValueActor`` (+ ``EGreedyModule``),
  ``TensorDictReplayBuffer(LazyTensorStorage)``, ``DQNLoss(delay_value=True, double_dqn=True)``,
  ``HardUpdate``.
* DAQN: ``DAQNAgent`` as ``daqn-train`` builds it (PlannerCollector: a stock Collector with the planner, MultiHeadQNet heads,
  OptionReplayBuffer, DDQN+MMC loss through ``DQNLearner``).

The rounds alternate (DQN, DAQN, DQN, DAQN, ...) after a warm-up past the learning start, so
slow phases of a shared machine hit both loops alike. Each round is timed by wall clock and by
this process's CPU time; the ratio of the medians is reported for both (CPU time is the robust
one on a shared machine: it does not count time other processes hold the core).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.loop_fps [round_frames] [rounds] [--env montezuma]``
(prints JSON; the default env is Four Rooms).
"""
from __future__ import annotations

import json
import statistics
import sys
import time

import torch

__all__ = ["DQNLoop", "DAQNLoop", "measure_loop_fps", "build_daqn_agent"]

ENV_NAME = "four_rooms"
FRAMES_PER_BATCH = 32
BATCH_SIZE = 32
UPDATE_EVERY = 4
OPTION_SLACK = 1_000  # extra warm-up frames: options (<= 500 steps) must end before replay counts them
HIDDEN = 256
LR = 2.5e-4


def _timers() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def preset_head_capacity(env_name: str) -> int:
    """The number of stacked L0 heads ``agent=daqn`` gives ``env_name`` (2,000 on Atari, 300 else)."""
    from daqn.presets import preset_config

    return int(preset_config("daqn", env_name).agent.network.head_capacity)


def build_daqn_agent(env, seed: int = 0, learning_starts: int = 1_000, capacity: int = 100_000,
                     head_capacity: int = 300):
    """A DAQNAgent with the project's default config but the given warm-up, replay and head capacity."""
    from daqn.agents.daqn_agent import DAQNAgent
    from daqn.config import (
        LearnerConfig, NetworkConfig, OptimConfig, PlannerConfig, ReplayConfig,
    )

    return DAQNAgent(
        env, device="cpu", seed=seed, planner=PlannerConfig(),
        network=NetworkConfig(hidden=HIDDEN, head_capacity=head_capacity),
        replay=ReplayConfig(capacity=capacity), optim=OptimConfig(name="rmsprop", lr=LR),
        learner=LearnerConfig(batch_size=BATCH_SIZE, update_every=UPDATE_EVERY, learning_starts=learning_starts),
    )


class DAQNLoop:
    """The DAQN training loop body of ``daqn.train`` (collect, store, update), resumable by rounds.

    Args:
        env_kwargs: extra ``make_env`` arguments (e.g. ``num_envs=2, parallel=True``).
    """

    name = "daqn"

    def __init__(self, seed: int = 0, learning_starts: int = 1_000, capacity: int = 100_000,
                 frames_per_batch: int = FRAMES_PER_BATCH, env_name: str = ENV_NAME, **env_kwargs):
        from daqn.envs import make_env

        self.env = make_env(env_name, seed=seed, **env_kwargs)
        try:
            self.agent = build_daqn_agent(self.env, seed, learning_starts, capacity,
                                          head_capacity=preset_head_capacity(env_name))
        except Exception:
            self.env.close()  # do not leave ParallelEnv workers behind
            raise
        self.collector = self.agent.make_collector(self.env, frames_per_batch=frames_per_batch, total_frames=-1)
        self._batches = iter(self.collector)
        self.frames = 0

    def run(self, frames: int) -> int:
        """Collect and learn for at least ``frames`` frames; returns the frames done."""
        done = 0
        while done < frames:
            batch = next(self._batches)
            self.agent.observe(batch)
            done += batch.numel()
        self.frames += done
        return done

    @property
    def num_updates(self) -> int:
        return self.agent.learner.num_updates

    def close(self) -> None:
        self.collector.shutdown()


class DQNLoop:
    """A textbook TorchRL DQN loop on the same env, trunk, batch, update ratio and optimizer."""

    name = "dqn"

    def __init__(self, seed: int = 0, learning_starts: int = 1_000, capacity: int = 100_000,
                 frames_per_batch: int = FRAMES_PER_BATCH, target_update_every: int = 30_000,
                 env_name: str = ENV_NAME):
        from tensordict.nn import TensorDictSequential
        from torchrl.collectors import Collector
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.modules import EGreedyModule, QValueActor
        from torchrl.objectives import DQNLoss, HardUpdate

        from daqn.agents.common import make_trunk
        from daqn.agents.learner import make_optimizer
        from daqn.envs import make_env

        torch.manual_seed(seed)
        self.env = make_env(env_name, seed=seed)
        obs_shape = tuple(self.env.observation_spec["observation"].shape)
        spec = self.env.action_spec
        trunk = make_trunk(obs_shape, HIDDEN)  # the DAQN agent's trunk: GridMLP, or NatureCNN on frames
        net = torch.nn.Sequential(trunk, torch.nn.Linear(trunk.feature_dim, int(spec.space.n)))
        self.actor = QValueActor(net, in_keys=["observation"], spec=spec)
        explore = EGreedyModule(spec, eps_init=1.0, eps_end=0.01, annealing_num_steps=100_000)
        self.explore = explore
        policy = TensorDictSequential(self.actor, explore)
        self.collector = Collector(self.env, policy, frames_per_batch=frames_per_batch, total_frames=-1,
                                   auto_register_policy_transforms=False)
        self.replay = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=BATCH_SIZE)
        self.loss = DQNLoss(self.actor, delay_value=True, double_dqn=True, action_space=spec)
        self.loss.make_value_estimator(gamma=0.99)
        self.target = HardUpdate(self.loss, value_network_update_interval=target_update_every)
        self.optimizer = make_optimizer(self.loss.parameters(), "rmsprop", lr=LR)
        self.learning_starts = int(learning_starts)
        self._batches = iter(self.collector)
        self._pending = 0
        self.frames = 0
        self.num_updates = 0

    def _update(self) -> float:
        sample = self.replay.sample()
        loss = self.loss(sample)["loss"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.loss.parameters(), 10.0)
        self.optimizer.step()
        self.target.step()
        self.num_updates += 1
        return float(loss.detach())

    def run(self, frames: int) -> int:
        """Collect and learn for at least ``frames`` frames; returns the frames done."""
        done = 0
        while done < frames:
            batch = next(self._batches)
            n = batch.numel()
            self.replay.extend(batch.reshape(-1))
            self.explore.step(n)
            if len(self.replay) >= self.learning_starts:
                self._pending += n
                for _ in range(self._pending // UPDATE_EVERY):
                    self._update()
                self._pending %= UPDATE_EVERY
            done += n
        self.frames += done
        return done

    def close(self) -> None:
        self.collector.shutdown()


def _round(loop, frames: int) -> tuple[float, float, int]:
    wall0, cpu0 = _timers()
    done = loop.run(frames)
    wall1, cpu1 = _timers()
    return done / max(wall1 - wall0, 1e-9), done / max(cpu1 - cpu0, 1e-9), done


def measure_loop_fps(round_frames: int = 2_000, rounds: int = 4, learning_starts: int = 1_000,
                     warmup_frames: int | None = None, seed: int = 0, env_name: str = ENV_NAME,
                     capacity: int = 100_000) -> dict:
    """FPS of both loops in alternating rounds; ``loop_fps_ratio_daqn_over_dqn`` (target >= 0.9).

    Args:
        round_frames: frames per timed round of each loop.
        rounds: timed rounds per loop (alternating DQN, DAQN, ...).
        learning_starts: replay size before updates start (same for both).
        warmup_frames: untimed frames per loop first (default: learning start + 1,000 frames:
            the option replay only counts transitions of finished options, so this makes both
            loops update at the full rate in every timed round; ``timed_updates`` shows it).

    Example:
        >>> measure_loop_fps(round_frames=256, rounds=1, learning_starts=64)["loop_fps_ratio_daqn_over_dqn"] > 0
        True
    """
    if round_frames < FRAMES_PER_BATCH or rounds < 1:
        raise ValueError(f"measure_loop_fps: need round_frames >= {FRAMES_PER_BATCH} and rounds >= 1, "
                         f"got round_frames={round_frames}, rounds={rounds}")
    warmup = learning_starts + OPTION_SLACK if warmup_frames is None else int(warmup_frames)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as daqn-train does
    loops = [DQNLoop(seed, learning_starts, capacity, env_name=env_name),
             DAQNLoop(seed, learning_starts, capacity, env_name=env_name)]
    try:
        for loop in loops:
            loop.run(warmup)
        walls = {loop.name: [] for loop in loops}
        cpus = {loop.name: [] for loop in loops}
        frames = {loop.name: 0 for loop in loops}
        updates0 = {loop.name: loop.num_updates for loop in loops}
        for _ in range(rounds):
            for loop in loops:
                wall, cpu, done = _round(loop, round_frames)
                walls[loop.name].append(wall)
                cpus[loop.name].append(cpu)
                frames[loop.name] += done
        dqn_wall, daqn_wall = statistics.median(walls["dqn"]), statistics.median(walls["daqn"])
        dqn_cpu, daqn_cpu = statistics.median(cpus["dqn"]), statistics.median(cpus["daqn"])
        updates = {loop.name: loop.num_updates - updates0[loop.name] for loop in loops}
    finally:
        for loop in loops:
            loop.close()
    return {
        "loop_fps_ratio_daqn_over_dqn": round(daqn_cpu / dqn_cpu, 3),
        "loop_fps_ratio_daqn_over_dqn_wall": round(daqn_wall / dqn_wall, 3),
        "daqn_fps_cpu": round(daqn_cpu, 1), "dqn_fps_cpu": round(dqn_cpu, 1),
        "daqn_fps_wall": round(daqn_wall, 1), "dqn_fps_wall": round(dqn_wall, 1),
        "round_ratios_cpu": [round(a / b, 3) for a, b in zip(cpus["daqn"], cpus["dqn"])],
        "timed_frames_per_loop": frames["daqn"], "rounds": rounds, "warmup_frames": warmup,
        "learning_starts": learning_starts, "timed_updates": updates, "target": 0.9,
        "ratio_basis": "median per-round frames / process CPU second (wall-clock ratio beside it)",
        "env": env_name, "batch_size": BATCH_SIZE, "update_every": UPDATE_EVERY,
        "frames_per_batch": FRAMES_PER_BATCH,
    }


if __name__ == "__main__":
    argv = sys.argv[1:]
    env_name = ENV_NAME
    if "--env" in argv:  # e.g. --env montezuma (84x84 frames: a 10k replay, the DQN one stores both frames)
        i = argv.index("--env")
        env_name = argv[i + 1]
        del argv[i:i + 2]
    args = [int(a) for a in argv[:2]]
    extra = {} if env_name == ENV_NAME else {"capacity": 10_000}
    print(json.dumps(measure_loop_fps(*args, env_name=env_name, **extra), indent=2))
