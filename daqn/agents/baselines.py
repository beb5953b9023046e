"""The paper's baselines in the same pipeline: Double DQN + MMC (``ddqn``) and pseudo-count IM (``im``).

Both use DAQN's L0 machinery with a single head (option 0 for every transition): the same trunk,
replay, loss and evaluation, but a plain TorchRL ``Collector`` and an epsilon annealed linearly
from 1 to 0.01 over 1M frames. The whole episode is the "option": its reward is the env reward
(plus the pseudo-count bonus for IM) and its terminal is the env's.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from daqn.agents.common import (
    DevicePolicy, StepHook, action_spec, make_learner, make_replay, make_trunk, mean_eval_return, observation_shape,
)
from daqn.agents.intrinsic import PseudoCountBonusTransform
from daqn.agents.policy import make_policy
from daqn.agents.pseudocount import GRID_LEVELS, PixelDensityModel, PseudoCounter, atari_symbols, grid_symbols
from daqn.agents.qnet import make_q_module


class AnnealedEpsilon(TensorDictModuleBase):
    """Writes ``head`` = 0 and a linearly annealed ``epsilon`` for the single-head baselines."""

    in_keys: list = []
    out_keys = ["head", "epsilon"]

    def __init__(self, start: float = 1.0, end: float = 0.01, frames: int = 1_000_000):
        super().__init__()
        self.start, self.end, self.frames = float(start), float(end), max(int(frames), 1)
        self.frames_seen = 0
        self.fixed: float | None = None

    @property
    def value(self) -> float:
        if self.fixed is not None:
            return self.fixed
        frac = min(self.frames_seen / self.frames, 1.0)
        return self.start + frac * (self.end - self.start)

    def step(self, frames: int) -> None:
        self.frames_seen += int(frames)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.batch_size
        tensordict.set("head", torch.zeros(shape, dtype=torch.int64, device=tensordict.device))
        tensordict.set("epsilon", torch.full(shape, self.value, dtype=torch.float32, device=tensordict.device))
        return tensordict


def make_bonus_transform(env, beta: float) -> PseudoCountBonusTransform:
    """Pseudo-count bonus over 42x42 / 8 grey levels for pixels, the symbolic room grid otherwise."""
    obs_shape = observation_shape(env)
    if obs_shape[-2:] == (84, 84):
        model = PixelDensityModel((42, 42), 8)
        counter = PseudoCounter(model, beta=beta, preprocess=atari_symbols)
        return PseudoCountBonusTransform(counter, region_key=None)
    spec = env.abstraction
    rooms = spec.sizes[spec.attributes.index("room")]
    model = PixelDensityModel(tuple(obs_shape[-2:]), GRID_LEVELS, regions=rooms, rows_per_pixel=16)
    return PseudoCountBonusTransform(PseudoCounter(model, beta=beta, preprocess=grid_symbols))


class DDQNAgent:
    """Double DQN with Mixed Monte-Carlo returns; ``intrinsic_beta > 0`` adds the IM bonus."""

    def __init__(self, env, device, seed: int, name: str = "ddqn", epsilon_start: float = 1.0,
                 epsilon_end: float = 0.01, epsilon_frames: int = 1_000_000, eval_epsilon: float = 0.01,
                 intrinsic_beta: float = 0.0, network=None, replay=None, optim=None, learner=None,
                 _target_: str | None = None):
        self.name, self.device = name, torch.device(device)
        self.bonus = None
        self.reward_key = ("next", "reward")
        if intrinsic_beta > 0:
            if not isinstance(env, TransformedEnv):
                raise ValueError(f"agent={name}: the pseudo-count bonus needs collector.num_envs=1")
            self.bonus = make_bonus_transform(env, intrinsic_beta)
            env.append_transform(self.bonus)
            self.reward_key = ("next", self.bonus.total_key)
        q = make_q_module(make_trunk(observation_shape(env), network.hidden),
                          int(action_spec(env).space.n), capacity=1).to(self.device)
        self.q_module = q
        self.schedule = AnnealedEpsilon(epsilon_start, epsilon_end, epsilon_frames)
        self.eval_epsilon = eval_epsilon
        greedy = DevicePolicy(make_policy(q, action_spec(env)), self.device,
                              in_keys=["observation", "head", "epsilon"], out_keys=["action"])
        self.policy = TensorDictSequential(self.schedule, greedy)
        self.replay = make_replay(env, replay, learner, self.device, seed)
        self.learner = make_learner(q, learner, optim)
        self.collector = None

    # -- the loop's interface ---------------------------------------------------------------
    def make_collector(self, env, frames_per_batch: int, total_frames: int):
        """A stock ``Collector`` over ``policy`` (``total_frames``: -1 no end, 0 nothing: a resumed
        run that is already finished)."""
        # the policy is not recurrent: no InitTracker / primer (TorchRL 0.16 would add one by default)
        self.collector = Collector(env, self.policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                                   auto_register_policy_transforms=False)
        return self.collector

    def _as_option_batch(self, batch: TensorDictBase) -> TensorDictBase:
        """The episode is the single option: env (or IM) reward and env terminal."""
        nxt = batch.get("next")
        nxt.set("option_reward", batch.get(self.reward_key).float())
        nxt.set("option_done", nxt.get("terminated").clone())
        nxt.set("option_truncated", nxt.get("truncated").clone())
        return batch

    def observe(self, batch: TensorDictBase) -> list[float]:
        self.schedule.step(batch.numel())
        self.replay.extend(self._as_option_batch(batch))
        out = self.learner.step(self.replay, batch.numel())
        return [out["loss"]] if out else []

    def evaluate(self, env, frames: int, epsilon: float | None = None, on_step=None,
                 report: dict | None = None) -> float:
        """Mean episode return over ``frames`` frames at ``epsilon``; ``report`` receives the
        finished episodes' ``"returns"``."""
        self.schedule.fixed = self.eval_epsilon if epsilon is None else epsilon
        policy = self.policy if on_step is None else TensorDictSequential(StepHook(on_step), self.policy)
        try:
            collector = Collector(env, policy, frames_per_batch=min(frames, 1000), total_frames=frames,
                                  auto_register_policy_transforms=False)
            result = mean_eval_return(collector, report)
            collector.shutdown()
        finally:
            self.schedule.fixed = None
        return result

    def stats(self) -> dict:
        return {"epsilon_mean": self.schedule.value}

    def draw_graph(self, path):
        return None

    def state_dict(self, replay_max_bytes: int = 0) -> dict:
        state = {"learner": self.learner.state_dict(), "epsilon_frames_seen": self.schedule.frames_seen}
        if self.bonus is not None:
            state["bonus"] = self.bonus.state_dict()
        if self.replay.nbytes() <= replay_max_bytes:
            state["replay"] = self.replay.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        self.schedule.frames_seen = state["epsilon_frames_seen"]
        if self.bonus is not None and "bonus" in state:
            self.bonus.load_state_dict(state["bonus"])
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
