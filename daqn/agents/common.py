"""Pieces both DAQN and the baselines build from config: trunk, replay, learner, evaluation."""
from __future__ import annotations

from typing import Iterable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from daqn.agents.learner import DQNLearner, make_optimizer
from daqn.agents.loss import DDQNMMCLoss
from daqn.agents.qnet import GridMLP, NatureCNN
from daqn.agents.replay import OptionReplayBuffer

PIXEL_SIZE = 84


def observation_shape(env: EnvBase) -> tuple[int, ...]:
    spec = env.observation_spec["observation"]
    return tuple(spec.shape[len(env.batch_size):])


def action_spec(env: EnvBase):
    """The action spec of ONE env (batched envs carry a batch dim in ``env.action_spec``)."""
    return env.action_spec_unbatched if len(env.batch_size) else env.action_spec


def frame_layout(obs_shape: tuple[int, ...]) -> tuple[tuple[int, ...], int]:
    """(shape of one stored frame, frames per observation) for the replay."""
    if obs_shape[-2:] == (PIXEL_SIZE, PIXEL_SIZE):
        stack = obs_shape[0] if len(obs_shape) == 3 else 1
        return (PIXEL_SIZE, PIXEL_SIZE), stack
    return obs_shape, 1


def make_trunk(obs_shape: tuple[int, ...], hidden: int) -> torch.nn.Module:
    """Nature-DQN convolutions for 84x84 frames (stacked or not), a small MLP for grid planes."""
    frame, stack = frame_layout(obs_shape)
    if frame == (PIXEL_SIZE, PIXEL_SIZE):
        return NatureCNN(in_channels=stack)
    return GridMLP(obs_shape, hidden=(hidden, hidden))


def make_replay(env: EnvBase, cfg, learner_cfg, device, seed: int, **keys) -> OptionReplayBuffer:
    """The option-tagged replay for ``env``'s observations (its dtype, frame layout and streams),
    sampling the learner's batch size by default."""
    frame, stack = frame_layout(observation_shape(env))
    num_envs = int(env.batch_size[0]) if len(env.batch_size) else 1
    return OptionReplayBuffer(
        capacity=cfg.capacity, obs_shape=frame, frame_stack=stack, gamma=learner_cfg.gamma, num_envs=num_envs,
        storage=cfg.storage, scratch_dir=cfg.scratch_dir, device=device, seed=seed,
        batch_size=learner_cfg.batch_size, obs_dtype=env.observation_spec["observation"].dtype, **keys,
    )


def make_learner(q_module, learner_cfg, optim_cfg, batch_transform=None, **loss_keys) -> DQNLearner:
    loss = DDQNMMCLoss(q_module, gamma=learner_cfg.gamma, beta=learner_cfg.beta,
                       action_gap=learner_cfg.action_gap)
    if loss_keys:
        loss.set_keys(**loss_keys)
    optimizer = make_optimizer(loss.parameters(), name=optim_cfg.name, lr=optim_cfg.lr)
    return DQNLearner(
        loss, optimizer, batch_size=learner_cfg.batch_size, update_every=learner_cfg.update_every,
        learning_starts=learner_cfg.learning_starts,
        target_update_every=learner_cfg.target_update_every, grad_clip=learner_cfg.grad_clip,
        batch_transform=batch_transform,
    )


class DevicePolicy(TensorDictModuleBase):
    """Runs a policy on ``device`` for an env that lives elsewhere (the CPU, usually)."""

    def __init__(self, policy, device: torch.device, in_keys: Iterable, out_keys: Iterable):
        super().__init__()
        self.policy = policy
        self.device = torch.device(device)
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.device.type == "cpu":
            return self.policy(tensordict)
        out = self.policy(tensordict.select(*self.in_keys, strict=False).to(self.device))
        for key in self.out_keys:
            tensordict.set(key, out.get(key).to(tensordict.device or "cpu"))
        return tensordict


class StepHook(TensorDictModuleBase):
    """Calls ``hook(tensordict)`` before each action, e.g. to grab a rendered frame for a video."""

    in_keys: list = []
    out_keys: list = []

    def __init__(self, hook):
        super().__init__()
        self.hook = hook

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.hook(tensordict)
        return tensordict


def finished_returns(batch: TensorDictBase, running: torch.Tensor) -> list[float]:
    """Env-reward returns of the episodes that end inside ``batch`` ([T] or [B, T])."""
    if batch.ndim == 1:
        batch = batch.unsqueeze(0)
    reward = batch.get(("next", "reward")).reshape(batch.shape[:2]).double()
    done = batch.get(("next", "done")).reshape(batch.shape[:2])
    out = []
    for t in range(batch.shape[1]):
        running += reward[:, t]
        for b in done[:, t].nonzero().flatten().tolist():
            out.append(float(running[b]))
            running[b] = 0.0
    return out


def mean_eval_return(batches: Iterable[TensorDictBase], report: dict | None = None) -> float:
    """Mean return over finished evaluation episodes (the unfinished one counts when none finished).

    ``report``, when given, receives ``"returns"``: the finished episodes' returns, in order.
    Torch's generators are restored afterwards: the evaluation's random actions do not shift the
    training's, so a run does not depend on how often, or how many ways, it is evaluated.
    """
    running, returns = None, []
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad(), torch.random.fork_rng():
        for batch in batches:
            if running is None:
                running = torch.zeros(batch.shape[0] if batch.ndim > 1 else 1, dtype=torch.float64)
            returns += finished_returns(batch, running)
    if report is not None:
        report["returns"] = list(returns)
    if returns:
        return float(sum(returns) / len(returns))
    return float(running.mean()) if running is not None else 0.0
