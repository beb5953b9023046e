"""The fast TorchRL path of the Atari envs: :class:`AtariEnv` and :class:`AtariTransformedEnv`.

Why not ``GymWrapper`` + ``CatFrames`` + the generic ``TransformedEnv`` step: for an 84x84
Atari step the generic path (gym packaging of ``info``, the info-dict reader, ``TensorDict.set``
validation per key, ``CatFrames``' buffer bookkeeping, the transforms' clone / inverse pass /
dispatch, ``torch.tensor`` per flag) cost about three times the emulation of the 4 raw frames.

* :class:`AtariEnv` steps :meth:`daqn.envs.atari.AtariPreprocessing.advance` (frame skip,
  max-pool, grayscale resize, RAM read into preallocated buffers), keeps the frame stack in one
  numpy array and builds each step's tensordict once, from tensors made with the right dtype
  and shape.
* :class:`AtariTransformedEnv` is ``TransformedEnv(AtariEnv, Compose(AbstractStateTransform,
  OptionSignalTransform, OptionKeysTransform))`` whose ``step`` computes the three transforms'
  outputs inline (the projection through
  :func:`~daqn.abstraction.projection.checked_projection`, the option signal and the planner's
  option keys on numpy scalars) while the transforms are exactly those three; anything else
  takes TorchRL's generic path, which gives the same values.

The data is that of the previous ``GymWrapper(AtariPreprocessing)`` + ``UnsqueezeTransform`` +
``CatFrames`` (padding "same" at reset) + transforms stack, key for key and bit for bit:
``tests/test_ale_fast.py`` steps both side by side (the reference with the three transforms
on TorchRL's generic path).

Written keys (root and ``next``): ``observation`` uint8 ``[frame_stack, 84, 84]``, ``ram``,
``ram_stable`` uint8 ``[128]``, ``lives``, ``room`` int64 ``[]``, ``life_lost`` bool ``[1]``,
any other ``info_spec`` key filled with its spec's zero; in ``next`` also ``reward`` float32
``[1]``, ``done``/``terminated``/``truncated`` bool ``[1]``. The transforms add ``abstract``
int64 ``[N]``, ``predicates`` bool ``[M]``, the option keys of
:mod:`daqn.abstraction.option_keys` (root and ``next``) and, in ``next``,
``option_reward``/``option_done``/``option_truncated``.
"""
from __future__ import annotations

import math
from typing import Mapping, Optional

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, TransformedEnv

from daqn.abstraction.option_keys import NO_OPTION, OPTION_KEYS
from daqn.abstraction.option_signal import signal_arrays
from daqn.abstraction.projection import checked_projection

__all__ = ["AtariEnv", "AtariTransformedEnv", "ATARI_INFO_SPEC"]

#: the true-state keys every Atari env writes
ATARI_INFO_SPEC = {
    "ram": Unbounded(shape=(128,), dtype=torch.uint8),
    "ram_stable": Unbounded(shape=(128,), dtype=torch.uint8),
    "lives": Unbounded(shape=(), dtype=torch.int64),
    "room": Unbounded(shape=(), dtype=torch.int64),
    "life_lost": Unbounded(shape=(1,), dtype=torch.bool),
}
_EMPTY = torch.Size([])


def _flag(value: bool) -> torch.Tensor:
    """bool ``[1]`` (``torch.tensor([x])`` costs ~3x more)."""
    return torch.from_numpy(np.array([value], dtype=np.bool_))


class AtariEnv(EnvBase):
    """TorchRL env of a preprocessed Atari game with a built-in frame stack.

    Args:
        gym_env: an :class:`~daqn.envs.atari.AtariPreprocessing` (``make_atari_gym_env``).
        frame_stack: frames per observation (the newest last; at reset the first frame
            fills every slot).
        info_spec: ``{key: TensorSpec}`` of extra true-state keys (a projection's
            ``info_keys``); keys other than the standard five are written as the spec's zero.
        device: where the tensordicts live (built on CPU, moved when another device is given).

    The gymnasium env is :attr:`gym_env`; :meth:`render` renders through it.

    Example:
        >>> from daqn.envs.atari import make_atari_gym_env
        >>> env = AtariEnv(make_atari_gym_env("montezuma"))
        >>> _ = env.set_seed(0)
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([3, 4, 84, 84])
    """

    def __init__(self, gym_env, frame_stack: int = 4, info_spec: Optional[Mapping] = None, device="cpu"):
        if int(frame_stack) < 1:
            raise ValueError(f"AtariEnv: frame_stack must be >= 1, got {frame_stack!r}")
        super().__init__(device=device, batch_size=_EMPTY)
        self.gym_env = gym_env
        self.frame_stack = int(frame_stack)
        side = int(gym_env.screen_size)
        extra = {k: v for k, v in dict(info_spec or {}).items() if k not in ATARI_INFO_SPEC}
        self._extra = {k: spec.zero() for k, spec in extra.items()}
        self._stack = np.zeros((self.frame_stack, side, side), np.uint8)
        self.on_cpu = self.device is None or self.device.type == "cpu"
        self._room_address = int(gym_env.room_address)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(self.frame_stack, side, side), dtype=torch.uint8),
            **{k: v.clone() for k, v in ATARI_INFO_SPEC.items()},
            **{k: v.clone() for k, v in extra.items()},
        )
        self.action_spec = Categorical(int(gym_env.action_space.n), shape=(), dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )

    # ------------------------------------------------------------------ values
    def _state_values(self, life_lost: bool) -> dict:
        g = self.gym_env
        ram = g.ram.copy()
        out = {
            "observation": torch.from_numpy(self._stack.copy()),
            "ram": torch.from_numpy(ram),
            "ram_stable": torch.from_numpy(g.ram_stable.copy()),
            "lives": torch.from_numpy(np.array(g.lives, dtype=np.int64)),
            "room": torch.from_numpy(np.array(ram[self._room_address], dtype=np.int64)),
            "life_lost": _flag(life_lost),
        }
        for key, zero in self._extra.items():
            out[key] = zero.clone()
        return out

    def step_values(self, action: int) -> tuple:
        """Play ``action``: the ``next`` entries as a ``{key: cpu tensor}`` dict, and the python
        ``(terminated, truncated, life_lost)`` flags."""
        frame, reward, terminated, truncated, life_lost = self.gym_env.advance(action)
        stack = self._stack
        if self.frame_stack > 1:
            stack[:-1] = stack[1:]  # numpy copes with the overlap
        stack[-1] = frame
        values = self._state_values(life_lost)
        values["reward"] = torch.from_numpy(np.array([reward], dtype=np.float32))
        values["done"] = _flag(terminated or truncated)
        values["terminated"] = _flag(terminated)
        values["truncated"] = _flag(truncated)
        return values, terminated, truncated, life_lost

    def to_tensordict(self, values: dict) -> TensorDictBase:
        """``values`` as an unbatched tensordict on the env's device."""
        if self.on_cpu:
            # built on the env's device: a device-less tensordict would be cast (copied key by
            # key) when EnvBase.step nests it under "next" of the cpu root
            return TensorDict(values, batch_size=_EMPTY, device=self.device, non_blocking=False)
        return TensorDict(values, batch_size=_EMPTY).to(self.device)

    # ------------------------------------------------------------------ EnvBase
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.to_tensordict(self.step_values(int(tensordict.get("action")))[0])

    def _reset(self, tensordict: Optional[TensorDictBase] = None, **kwargs) -> TensorDictBase:
        frame, _ = self.gym_env.reset(**kwargs)
        self._stack[:] = frame  # CatFrames' padding="same": the first frame fills the stack
        values = self._state_values(False)
        values["done"] = _flag(False)
        values["terminated"] = _flag(False)
        values["truncated"] = _flag(False)
        return self.to_tensordict(values)

    def _set_seed(self, seed: Optional[int]) -> None:
        # as GymWrapper does with gymnasium: seeding is a reset with that seed (no-op starts
        # included); the next reset goes on from the seeded generators
        self.reset(seed=seed)

    # ------------------------------------------------------------------ misc
    def render(self, *args, **kwargs):
        return self.gym_env.render(*args, **kwargs)

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            self.gym_env.close()
        finally:
            super().close(raise_if_closed=raise_if_closed)


class AtariTransformedEnv(TransformedEnv):
    """``TransformedEnv(AtariEnv, Compose(AbstractStateTransform, OptionSignalTransform, OptionKeysTransform))``, fused.

    While the transforms are exactly those three (nothing appended, removed or replaced), the
    env is on CPU and the input is a plain unbatched ``TensorDict`` on the env's device, without
    ``"next"``/``"_step"`` entries, with planner keys of the collector's shapes (``[N]``,
    ``[N]``, ``[]``) and option keys, where present, of the declared dtypes and shapes,
    ``step``, ``_step`` and ``step_and_maybe_reset`` compute in one pass what the generic path
    computes:

    * ``abstract``/``predicates``: :func:`~daqn.abstraction.projection.checked_projection` of
      the projection on the numpy true state, as ``AbstractStateTransform`` does unbatched;
    * ``option_reward``/``option_done``/``option_truncated``: the option signal of
      ``OptionSignalTransform`` (``signal_arrays``; its ``step_cap`` and life-loss keys are
      read from the transform at every step) from the *root* ``option_start`` /
      ``option_goal`` / ``option_steps`` (the running option);
    * the option keys of ``OptionKeysTransform`` in ``next`` (:meth:`_option_keys_step`): the
      root's carried, ``option_steps`` + 1 and ``option_return`` + reward while ``option_id !=
      NO_OPTION``, else ``option_start``/``option_start_predicates`` from the new abstract
      state and 0; keys absent from the root take their reset defaults, as the transform does;
    * ``step`` sets ``"next"`` without ``EnvBase``'s post-processing (the values already have
      the spec's shapes and every done key);
    * ``step_and_maybe_reset`` builds the next root as ``step_mdp`` does (the root's entries
      but ``"next"``, the done, reset and reward keys; then the observation (option keys
      included), state-reward and done entries of ``"next"``, the same tensors) and resets
      only when the episode ended, through TorchRL's reset (the transforms' ``_reset``: the
      option keys' defaults; no transform has a post-step-mdp hook).

    Anything else takes TorchRL's generic path, which produces the same values.
    ``tests/test_ale_fast.py`` checks both paths against the previous implementation.

    Args:
        base: the :class:`AtariEnv`.
        abstraction: an :class:`~daqn.abstraction.transform.AbstractStateTransform`.
        option: an :class:`~daqn.abstraction.option_signal.OptionSignalTransform`.
        option_keys: an :class:`~daqn.abstraction.option_keys.OptionKeysTransform`.
    """

    def __init__(self, base: AtariEnv, abstraction, option, option_keys):
        compose = Compose(abstraction, option, option_keys)
        super().__init__(base, compose)
        self._fused = None
        keys = (abstraction.abstract_key, abstraction.predicates_key, *abstraction.in_keys, option.abstract_key,
                option.life_lost_key, option.lives_key, option.reward_key, option.done_key, option.truncated_key,
                option.start_key, option.goal_key, option.steps_key, option_keys.abstract_key,
                option_keys.predicates_key, option_keys.reward_key)
        spec = abstraction.spec
        if not (all(k is None or isinstance(k, str) for k in keys) and option.abstract_key == abstraction.abstract_key
                and option_keys.abstract_key == abstraction.abstract_key
                and option_keys.predicates_key == abstraction.predicates_key and option_keys.reward_key == "reward"
                and (option_keys.num_attributes, option_keys.num_predicates) == (spec.num_attributes,
                                                                                 spec.num_predicates)
                and isinstance(base, AtariEnv) and base.on_cpu):
            return
        # (stored in a tuple: an nn.Module attribute is looked up through Module.__getattr__)
        self._modules_fused = (compose, abstraction, option)
        self._chain = (abstraction, option, option_keys)
        self._projection = abstraction.projection
        self._step_values, self._to_tensordict = base.step_values, base.to_tensordict
        self._in_keys = tuple(abstraction.in_keys)
        self._num_attributes = n = spec.num_attributes
        self._num_predicates = m = spec.num_predicates
        self._device = base.device
        # the option keys' (dtype, shape); a root entry of another dtype or shape takes the generic
        # path where it enters a computation (whose broadcast / promotion follows the input); the
        # carried keys (None) are passed on as they are, on both paths
        self._option_key_specs = tuple(
            (key, dtype, torch.Size(shape)) for key, dtype, shape in (
                ("head", torch.int64, ()), ("option_id", torch.int64, ()), ("option_start", torch.int64, (n,)),
                ("option_start_predicates", torch.bool, (m,)), ("option_goal", torch.int64, (n,)),
                ("epsilon", torch.float32, ()), ("option_eval", torch.bool, ()), ("option_steps", torch.int64, ()),
                ("option_return", torch.float64, ())))
        obs_spec = self.observation_spec
        if tuple(key for key, _, _ in self._option_key_specs) != OPTION_KEYS or any(  # the transform changed
                key not in obs_spec.keys() or (obs_spec[key].dtype, obs_spec[key].shape) != (dtype, shape)
                for key, dtype, shape in self._option_key_specs):
            return
        carried = ("head", "option_goal", "epsilon", "option_eval")
        self._root_checks = tuple((key, None, None) if key in carried else (key, dtype, shape)
                                  for key, dtype, shape in self._option_key_specs)
        # step_mdp's key sets (keep_other=True, exclude_reward=True, exclude_done=False,
        # exclude_action=False), computed once: the fused path only runs with these transforms
        done_keys, reward_keys = list(self.done_keys), list(self.reward_keys)
        obs_keys, state_keys = list(self.observation_keys), list(self.state_keys)
        flat = all(isinstance(k, str) for k in (*done_keys, *reward_keys, *obs_keys, *state_keys, *self.reset_keys))
        self._root_drop = frozenset(["next", *done_keys, *self.reset_keys, *(set(reward_keys) - set(state_keys))])
        self._from_next = tuple(dict.fromkeys([*obs_keys, *(k for k in reward_keys if k in state_keys), *done_keys]))
        self._fused_root = flat
        self._fused = True

    # ------------------------------------------------------------------ fused path
    def _fused_step(self, tensordict: TensorDictBase):
        """``(next values, ended, root entries)`` of one fused step, or None where the generic path applies."""
        if self._fused is None or type(tensordict) is not TensorDict or tensordict.batch_size:
            return None
        compose, abstraction, option = self._modules_fused
        if (tensordict.device != self._device or self.transform is not compose
                or tuple(compose.transforms) != self._chain):  # a transform appended, removed or replaced
            return None
        items = dict(tensordict.items())  # one pass: a TensorDict.get per key costs more
        if "next" in items or "_step" in items:
            return None
        root_options = []
        for key, dtype, shape in self._root_checks:
            value = items.get(key)
            if value is not None and (type(value) is not torch.Tensor or (dtype is not None and (
                    value.dtype is not dtype or value.shape != shape))):
                return None
            root_options.append(value)
        n = self._num_attributes
        goal = steps = None
        start = items.get(option.start_key)
        if start is not None:
            goal, steps = items.get(option.goal_key), items.get(option.steps_key)
            if type(start) is not torch.Tensor or start.shape != (n,) or (goal is not None and (
                    type(goal) is not torch.Tensor or goal.shape != (n,))) or (
                    steps is not None and (type(steps) is not torch.Tensor or steps.numel() != 1)):
                return None
        else:  # no planner: explore option started at the current abstract state
            start = items.get(option.abstract_key)
            if start is not None and (type(start) is not torch.Tensor or start.shape != (n,)):
                return None
        action = items.get("action")
        if action is None:
            return None
        values, terminated, truncated, life_lost = self._step_values(int(action))
        # AbstractStateTransform on one state: the projection reads the numpy true state
        abstract, preds = checked_projection(self._projection, {k: values[k].numpy() for k in self._in_keys})
        values[abstraction.abstract_key] = torch.from_numpy(abstract)
        values[abstraction.predicates_key] = torch.from_numpy(preds)
        # OptionSignalTransform on one transition: the same rule, on numpy arrays
        ends = [np.asarray(terminated)]
        if option.life_lost_key is not None:
            lost = life_lost if option.life_lost_key == "life_lost" else values.get(option.life_lost_key)
            if lost is not None:
                ends.append(np.asarray(lost))
        if option.lives_key is not None:
            before, after = items.get(option.lives_key), values.get(option.lives_key)
            if before is not None and after is not None:
                ends.append(after.numpy() < before.numpy())
        reward, done, option_truncated = signal_arrays(
            np, abstract if start is None else start.numpy(), None if goal is None else goal.numpy(), abstract,
            ends, np.asarray(truncated), None if steps is None else steps.numpy().reshape(()), option.step_cap)
        values[option.reward_key] = reward
        values[option.done_key] = done
        values[option.truncated_key] = option_truncated
        # OptionKeysTransform: reads the root's option keys, after the signal used them
        self._option_keys_step(root_options, values, values[abstraction.abstract_key],
                               values[abstraction.predicates_key])
        return values, terminated or truncated, items

    @staticmethod
    def _option_keys_step(root: list, values: dict, abstract: torch.Tensor, preds: torch.Tensor) -> None:
        """``OptionKeysTransform._step`` on one CPU transition, into ``values`` (the ``next`` entries).

        ``root``: the root's option keys in ``OPTION_KEYS`` order, None where absent (then the
        reset default: ``head`` 0, ``option_id`` NO_OPTION, ``option_start`` /
        ``option_start_predicates`` the new abstract state, ``option_goal`` -1, ``epsilon`` 1,
        ``option_eval`` False, ``option_steps`` / ``option_return`` 0); ``abstract`` / ``preds``:
        the new abstract state's tensors. The sums are those of the transform (int64; float64
        of the float32 reward, on python scalars: the same bits). As the transform carries the
        root's tensors of the other keys, this carries the root's ``option_start`` /
        ``option_start_predicates`` while an option runs, the new ``abstract`` / ``predicates``
        otherwise, and the root's zero count / return in a stretch without option (their values
        are the transform's; the tensors are shared, so write option keys out of place, as
        ``PlannerPolicy`` does).
        """
        head, option_id, start, start_preds, goal, epsilon, evaluation, steps, ret = root
        if option_id is not None and option_id.item() != NO_OPTION:  # an option runs: count it
            new_steps = torch.from_numpy(np.array(1 if steps is None else steps.item() + 1, np.int64))
            total = (0.0 if ret is None else ret.item()) + values["reward"].item()
            new_ret = torch.from_numpy(np.array(total, np.float64))
            if start is None:
                start = abstract
            if start_preds is None:
                start_preds = preds
        else:  # no option: a fresh explore option from the new abstract state
            if steps is None or steps.item() != 0:
                steps = torch.from_numpy(np.zeros((), np.int64))
            if ret is None or ret.item() != 0.0 or math.copysign(1.0, ret.item()) < 0:  # +0.0, as np.where
                ret = torch.from_numpy(np.zeros((), np.float64))
            new_steps, new_ret, start, start_preds = steps, ret, abstract, preds
            if option_id is None:
                option_id = torch.from_numpy(np.array(NO_OPTION, np.int64))
        values["head"] = torch.from_numpy(np.zeros((), np.int64)) if head is None else head
        values["option_id"] = option_id
        values["option_start"] = start
        values["option_start_predicates"] = start_preds
        if goal is None:
            goal = torch.from_numpy(np.full(tuple(abstract.shape), -1, np.int64))
        values["option_goal"] = goal
        values["epsilon"] = torch.from_numpy(np.ones((), np.float32)) if epsilon is None else epsilon
        values["option_eval"] = torch.from_numpy(np.zeros((), np.bool_)) if evaluation is None else evaluation
        values["option_steps"] = new_steps
        values["option_return"] = new_ret

    def _next_root(self, tensordict: TensorDictBase, items: dict, values: dict) -> TensorDictBase:
        """``step_mdp(tensordict)``, where the root (``items``, its entries before the step) holds
        plain tensors only."""
        drop = self._root_drop
        root = {}
        for key, value in items.items():
            if key in drop:
                continue
            if type(value) is not torch.Tensor:  # nested / non-tensor data: TorchRL's own step_mdp
                return self.step_mdp(tensordict)
            root[key] = value
        for key in self._from_next:
            root[key] = values[key]
        return TensorDict(root, batch_size=_EMPTY, device=self._device, non_blocking=False)

    # ------------------------------------------------------------------ EnvBase
    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self._fused_step(tensordict)
        if out is None:
            return super().step(tensordict)
        tensordict.set("next", self._to_tensordict(out[0]))
        return tensordict

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self._fused_step(tensordict)
        if out is None:
            return super()._step(tensordict)
        return self._to_tensordict(out[0])

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        out = self._fused_step(tensordict)
        if out is None:
            return super().step_and_maybe_reset(tensordict)
        values, ended, items = out
        tensordict.set("next", self._to_tensordict(values))
        if self._fused_root:
            root = self._next_root(tensordict, items, values)
        else:
            root = self.step_mdp(tensordict)
        # maybe_reset resets where "done" is set: only an ended episode can have it; the reset
        # is TorchRL's (OptionKeysTransform._reset writes the option keys' defaults)
        return tensordict, (self.maybe_reset(root) if ended else root)
