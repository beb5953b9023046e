"""TorchRL transform adding the pseudo-count exploration bonus (the IM baseline's reward).

On every env step the bonus of the NEXT observation is written next to the env reward;
the env reward itself stays untouched so that evaluation reports the true return, and
the learner trains on ``("next", total_key)`` = reward + bonus.
"""

from __future__ import annotations

import contextlib

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.tensor_specs import Unbounded
from torchrl.envs.transforms import Transform

from daqn.agents.pseudocount import PseudoCounter

__all__ = ["PseudoCountBonusTransform"]


class PseudoCountBonusTransform(Transform):
    """Writes ``("next", out_key)`` = pseudo-count bonus and ``("next", total_key)`` = reward + bonus.

    Args:
        counter: the `PseudoCounter` (density model + beta + preprocessing).
        in_key: observation key read from the step output.
        reward_key: env reward key (left unchanged).
        out_key: where the bonus goes.
        total_key: where reward + bonus goes (the learner's reward key for IM).
        update: update the density model on every step; set ``transform.update = False``
            (or use ``with transform.frozen():``) during evaluation.
        region_key: integer key naming the room (e.g. ``"room"``); read when present so that
            identical-looking rooms are separate frames for the density model.

    Batched envs are handled by looping over the batch (the model is sequential anyway).
    The model is not updated on reset observations: every visited frame after the first
    step of an episode is counted once, when it is the next observation of a step.

    Example:
        >>> from daqn.agents.pseudocount import PixelDensityModel, PseudoCounter, atari_symbols
        >>> counter = PseudoCounter(PixelDensityModel((42, 42), 8), preprocess=atari_symbols)
        >>> env = TransformedEnv(base_env, PseudoCountBonusTransform(counter))  # doctest: +SKIP
        >>> td = env.rollout(3)  # doctest: +SKIP
        >>> td["next", "im_reward"].shape  # doctest: +SKIP
        torch.Size([3, 1])
    """

    def __init__(
        self,
        counter: PseudoCounter,
        in_key: NestedKey = "observation",
        reward_key: NestedKey = "reward",
        out_key: NestedKey = "intrinsic_reward",
        total_key: NestedKey = "im_reward",
        update: bool = True,
        region_key: NestedKey | None = "room",
    ):
        if not isinstance(counter, PseudoCounter):
            raise TypeError(f"PseudoCountBonusTransform: counter must be a PseudoCounter, got {type(counter)}")
        super().__init__(in_keys=[in_key, reward_key], out_keys=[out_key, total_key])
        self.counter = counter
        self.in_key = in_key
        self.reward_key = reward_key
        self.out_key = out_key
        self.total_key = total_key
        self.update = bool(update)
        self.region_key = region_key

    @contextlib.contextmanager
    def frozen(self):
        """Evaluate bonuses without updating the density model inside the block."""
        previous = self.update
        self.update = False
        try:
            yield self
        finally:
            self.update = previous

    # ------------------------------------------------------------------ stepping
    def _bonus(self, observation: torch.Tensor, regions: torch.Tensor | None, batch_shape) -> torch.Tensor:
        frames = observation.reshape(-1, *observation.shape[len(batch_shape) :])
        region_list = [0] * frames.shape[0]
        if regions is not None:
            regions = regions.reshape(frames.shape[0], -1)
            if regions.shape[1] != 1:
                raise ValueError(
                    f"PseudoCountBonusTransform: {self.region_key!r} must hold one room index per env, "
                    f"got shape {tuple(regions.shape[1:])} per env (one-hot is not supported)"
                )
            region_list = regions[:, 0].tolist()
        frames_np = frames.detach().cpu().numpy()
        bonus = [
            self.counter.bonus(frame, region=int(region), update=self.update)
            for frame, region in zip(frames_np, region_list)
        ]
        return torch.tensor(bonus, dtype=torch.float32).reshape(*batch_shape, 1)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        observation = next_tensordict.get(self.in_key, None)
        if observation is None:
            raise KeyError(f"PseudoCountBonusTransform: step output has no observation key {self.in_key!r}")
        reward = next_tensordict.get(self.reward_key, None)
        if reward is None:
            raise KeyError(f"PseudoCountBonusTransform: step output has no reward key {self.reward_key!r}")
        regions = None
        if self.region_key is not None:
            regions = next_tensordict.get(self.region_key, None)
        bonus = self._bonus(observation, regions, next_tensordict.batch_size)
        bonus = bonus.to(reward.device).reshape(reward.shape)
        next_tensordict.set(self.out_key, bonus)
        next_tensordict.set(self.total_key, reward.to(torch.float32) + bonus)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "PseudoCountBonusTransform works on env steps only (append it to a TransformedEnv); "
            "the density model must see frames in visit order"
        )

    # --------------------------------------------------------------------- specs
    def transform_reward_spec(self, reward_spec):
        reference = reward_spec[self.reward_key]
        for key in (self.out_key, self.total_key):
            reward_spec[key] = Unbounded(shape=reference.shape, device=reference.device, dtype=torch.float32)
        return reward_spec

    # --------------------------------------------------------------- checkpoints
    def get_extra_state(self):
        return {"update": self.update, "counter": self.counter.state_dict()}

    def set_extra_state(self, state):
        self.update = bool(state["update"])
        self.counter.load_state_dict(state["counter"])
