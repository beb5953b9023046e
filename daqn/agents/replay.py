"""OptionReplayBuffer: option-tagged replay with frames stored once and Monte-Carlo returns.

Why (paper, "Low Level Learner"): every L0 option head is trained with Double DQN mixed with a
Monte-Carlo return (Ostrovski et al. 2017) from one shared replay. So the buffer must (1) know
each transition's option, (2) hold an option's transitions until the option ends so the return
``R_t = r_t + gamma R_{t+1}`` (ending at the option's end) is known, and (3) fit ~1M Atari
transitions: frames are kept once in a :class:`~daqn.agents.frame_storage.FrameRing` and stacks
/ next observations are rebuilt at sample time.

It is a :class:`torchrl.data.TensorDictReplayBuffer` built from TorchRL's own roles:

- storage: a stock ``LazyTensorStorage`` / ``LazyMemmapStorage`` of compact transition rows
  (ids, flags, rewards, the frame serials), round-robin writer (the paper's replay);
- transform (:class:`OptionRunTransform`): its inverse, run by ``extend`` like TorchRL's
  ``Reward2GoTransform`` / ``MultiStepTransform``, holds each stream's transitions until their
  option ends, writes their new frames into the ring and computes ``mc_return``; its forward, run
  by ``sample``, rebuilds observations and next observations from the ring;
- sampler (:class:`IntactSampler`): uniform draws, redrawn where the frame ring has since
  overwritten a frame the transition needs, so a stale frame is never returned.

So a stock collector's batches go in with ``rb.extend(batch)``, and ``add``, ``__iter__``,
``append_transform``, ``dumps`` / ``loads`` work as for any TorchRL buffer.
"""
from __future__ import annotations

from itertools import islice
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import Transform

from daqn import fast_paths
from daqn.agents.frame_storage import FrameRing
from daqn.errors import ConfigError

__all__ = ["IntactSampler", "OptionReplayBuffer", "OptionRunTransform", "discounted_returns"]

NestedKey = str | tuple[str, ...]

# Flags copied from ("next", name) into storage, stored as bool [1].
_FLAGS = ("option_done", "option_truncated", "terminated", "truncated", "done")
# Stored columns with a trailing [1] (TorchRL reward / done convention).
_COLUMNS_1 = (*_FLAGS, "option_reward", "reward", "mc_return")
_MAX_REDRAWS = 16
# Columns the buffer always stores (extra keys may not reuse these names).
_STORED = (*_COLUMNS_1, "action", "head", "option_eval", "obs_serial", "next_offset", "index")
# Extra keys computed by the buffer when a run ends, not read from the batch:
STEPS_LEFT = "run_steps_left"  # steps left in the run after this transition
RUN_END = "run_end"  # ("run_end", name): ("next", name) at the run's last transition


def _storage_name(key: NestedKey) -> str:
    """Flat storage column of an extra key: ``"x"``, ``("next", "x")`` -> ``"next_x"``,
    ``("run_end", "x")`` -> ``"run_end_x"``."""
    if isinstance(key, str):
        return key
    if len(key) == 1:
        return key[0]
    if len(key) == 2 and key[0] in ("next", RUN_END):
        return f"{key[0]}_{key[1]}"
    raise ValueError(f"OptionReplayBuffer: extra key {key!r} must be a name, ('next', name) or "
                     f"('{RUN_END}', name)")


def _as_keys(keys) -> tuple:
    """Extra keys as hashable names / tuples (Hydra and checkpoints hand lists)."""
    return tuple(k if isinstance(k, str) else tuple(k) for k in keys)


def _computed(key: NestedKey) -> bool:
    """Extra keys the buffer computes at the run's end rather than reads from the batch."""
    return key == STEPS_LEFT or (isinstance(key, tuple) and len(key) == 2 and key[0] == RUN_END)


def discounted_returns(rewards: Sequence[float], gamma: float) -> list[float]:
    """``R_t = r_t + gamma * R_{t+1}`` with ``R`` = 0 after the last reward (float64 accumulation)."""
    out = [0.0] * len(rewards)
    acc = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        acc = float(rewards[i]) + gamma * acc
        out[i] = acc
    return out


class OptionRunTransform(Transform):
    """The buffer's codec between collector batches and its compact stored rows.

    ``inv`` (``extend``): a ``[B, T]`` batch (``[T]`` for one stream) goes in; each stream's steps
    wait until their option run ends (option done / truncated, episode end, ``end_keys``); a run's
    rows come out with ``mc_return`` (and the computed extra keys) once it has ended, the new
    frames of every step written once into the frame ring. ``None`` when no run ended.

    ``forward`` (``sample``): stored rows go in; transitions come out with ``observation`` and
    ``("next", "observation")`` rebuilt from the ring (``[N, frame_stack, *frame]`` stacks, or
    single frames when ``frame_stack == 1``), ids as int64 and the flags under ``"next"``.

    Built by :class:`OptionReplayBuffer`, which passes its arguments through.
    """

    def __init__(self, frames: FrameRing, *, frame_stack: int, gamma: float, num_envs: int,
                 reward_key: NestedKey, done_key: NestedKey, end_keys: Sequence[NestedKey],
                 extra_keys: tuple, device: torch.device) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.frames = frames
        self.obs_shape = frames.frame_shape
        self.frame_stack, self.gamma, self.num_envs = int(frame_stack), float(gamma), int(num_envs)
        self.reward_key, self.done_key, self.end_keys = reward_key, done_key, tuple(end_keys)
        self.extra_keys, self.device = extra_keys, torch.device(device)
        # Serial of each stream's current observation frame; -1 = stream at an episode start.
        self.last_serial = [-1] * self.num_envs
        # Per stream: chunks of stored-dtype columns ([n] tensors) waiting for the option end.
        self.pending: list[list[dict[str, torch.Tensor]]] = [[] for _ in range(self.num_envs)]

    # ------------------------------------------------------------------ extend side
    def _inv_call(self, batch: TensorDictBase) -> TensorDictBase | None:
        if batch.batch_dims == 1:
            if self.num_envs != 1:
                raise ValueError(
                    f"OptionReplayBuffer.extend: got a [T] batch but num_envs={self.num_envs}; "
                    "pass [B, T]"
                )
            batch = batch.unsqueeze(0)
        if batch.batch_dims != 2 or batch.shape[0] != self.num_envs:
            raise ValueError(
                f"OptionReplayBuffer.extend: batch shape {tuple(batch.shape)} is not "
                f"[num_envs={self.num_envs}, T]"
            )
        if batch.shape[1] == 0:
            return None
        meta, ends, obs, nxt = self._read_columns(batch)
        committed: list[dict[str, torch.Tensor]] = []
        for env in range(self.num_envs):
            obs_serial, next_serial = self._write_frames(env, obs[env], nxt[env], meta["done"][env])
            row = {k: v[env] for k, v in meta.items()}
            row["obs_serial"] = obs_serial
            row["next_offset"] = (next_serial - obs_serial).to(torch.int32)
            start = 0
            for end in ends[env].nonzero().squeeze(-1).tolist():
                committed.append(self._commit(env, {k: v[start : end + 1] for k, v in row.items()}))
                start = end + 1
            if start < ends.shape[1]:
                # clone: collectors may reuse (overwrite) their output tensors in place
                self.pending[env].append({k: v[start:].clone() for k, v in row.items()})
        if not committed:
            return None
        data = {k: torch.cat([c[k] for c in committed]) for k in committed[0]}
        n = data["obs_serial"].shape[0]
        return TensorDict({k: (v.unsqueeze(-1) if k in _COLUMNS_1 else v) for k, v in data.items()}, [n])

    def _new_frame(self, obs: torch.Tensor | None, where: str) -> torch.Tensor:
        """Newest frame of each observation in ``obs`` [B, T, ...]."""
        if obs is None:
            raise KeyError(f"OptionReplayBuffer.extend: batch lacks required key {where}")
        if obs.dtype != self.frames.dtype:
            raise TypeError(f"OptionReplayBuffer.extend: {where} must be {self.frames.dtype} (the buffer's "
                            f"obs_dtype), got {obs.dtype}")
        tail = tuple(obs.shape[2:])
        if tail == self.obs_shape:
            return obs
        if tail == (self.frame_stack, *self.obs_shape):
            return obs[:, :, -1]  # env-side frame stack: only the last frame is new
        raise ValueError(
            f"OptionReplayBuffer.extend: {where} has per-step shape {tail}; expected one frame "
            f"{self.obs_shape} or a stack {(self.frame_stack, *self.obs_shape)}"
        )

    @staticmethod
    def _column(td: TensorDictBase, key: NestedKey, default=None) -> torch.Tensor:
        """One value per step of ``key`` as [B, T] (or ``default`` when absent)."""
        value = td.get(key, None)
        if value is None:
            if default is None:
                raise KeyError(f"OptionReplayBuffer.extend: batch lacks required key {key!r}")
            return default
        if value.numel() != td.numel():
            raise ValueError(
                f"OptionReplayBuffer.extend: {key!r} has shape {tuple(value.shape)}; expected one "
                f"value per step ({list(td.shape)} or {list(td.shape) + [1]})"
            )
        return value.reshape(td.shape)

    def _read_columns(self, td: TensorDictBase):
        """Stored-dtype metadata [B, T], option-run ends [B, T], new obs / next frames."""
        col = self._column
        done = col(td, ("next", "done")).bool()
        terminated = col(td, ("next", "terminated"), done).bool()
        truncated = col(td, ("next", "truncated"), done & ~terminated).bool()
        reward = col(td, ("next", "reward")).float()
        flags = {
            "done": done,
            "terminated": terminated,
            "truncated": truncated,
            # Baseline without options: the episode is the one "option".
            "option_done": col(td, ("next", "option_done"), terminated).bool(),
            "option_truncated": col(td, ("next", "option_truncated"), truncated).bool(),
        }
        option_reward = col(td, ("next", "option_reward"), reward).float()
        known = {("next", k): v for k, v in flags.items()}
        known[("next", "reward")] = reward
        known[("next", "option_reward")] = option_reward
        ret_reward = known.get(self.reward_key)
        if ret_reward is None:
            ret_reward = col(td, self.reward_key).float()
        ends = done.clone()
        for key in (*self.end_keys, self.done_key):
            ends |= known[key] if key in known else col(td, key).bool()

        action = col(td, "action")
        if action.is_floating_point() or (action < 0).any() or (action > 255).any():
            raise ValueError(
                "OptionReplayBuffer.extend: 'action' must be integer indices in [0, 255] "
                f"(stored as uint8), got dtype {action.dtype}"
            )
        head = col(td, "head", torch.zeros(td.shape, dtype=torch.int64))
        if (head < 0).any() or (head > torch.iinfo(torch.int16).max).any():
            raise ValueError("OptionReplayBuffer.extend: 'head' must be in [0, 32767]")
        option_eval = col(td, "option_eval", torch.zeros(td.shape, dtype=torch.bool))
        meta = {
            "action": action.to(torch.uint8),
            "head": head.to(torch.int16),
            "option_eval": option_eval.bool(),
            "option_reward": option_reward,
            "reward": reward,
            "ret_reward": ret_reward.float(),
            **flags,
        }
        for key in self.extra_keys:
            if not _computed(key):
                value = col(td, key)
                if value.is_floating_point():
                    raise ValueError(f"OptionReplayBuffer.extend: extra key {key!r} must be integer, got {value.dtype}")
                meta[_storage_name(key)] = value.to(torch.int32)
        obs = self._new_frame(td.get("observation", None), "'observation'")
        nxt = self._new_frame(td.get(("next", "observation"), None), "('next', 'observation')")
        return meta, ends, obs, nxt

    def _write_frames(self, env: int, obs: torch.Tensor, nxt: torch.Tensor, done: torch.Tensor):
        """Write each new frame of one stream once; return (obs serial, next-obs serial) per step."""
        T = done.shape[0]
        last = self.last_serial[env]
        is_start = torch.cat([torch.tensor([last < 0]), done[:-1]])
        starts_cum = torch.cumsum(is_start.long(), 0)
        next_local = torch.arange(T) + starts_cum
        obs_local = next_local - 1
        n = T + int(starts_cum[-1])
        frames = torch.empty(n, *self.obs_shape, dtype=self.frames.dtype)
        frames[next_local] = nxt
        frames[obs_local[is_start]] = obs[is_start]
        delta = torch.zeros(n, dtype=torch.int64)
        delta[next_local] = 1
        base = self.frames.written
        if not bool(is_start[0]):
            delta[next_local[0]] = base + int(next_local[0]) - last
        self.frames.write(frames, delta)
        obs_serial = base + obs_local
        if not bool(is_start[0]):
            obs_serial[0] = last
        next_serial = base + next_local
        self.last_serial[env] = -1 if bool(done[-1]) else int(next_serial[-1])
        return obs_serial, next_serial

    def _commit(self, env: int, last_chunk: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Close the option run of ``env``: compute mc_return over it and return its rows."""
        chunks = [*self.pending[env], last_chunk]
        self.pending[env] = []
        run = {k: torch.cat([c[k] for c in chunks]) for k in last_chunk}
        returns = discounted_returns(run.pop("ret_reward").tolist(), self.gamma)
        run["mc_return"] = torch.tensor(returns, dtype=torch.float32)
        n = len(returns)
        for key in self.extra_keys:
            if key == STEPS_LEFT:
                run[STEPS_LEFT] = torch.arange(n - 1, -1, -1, dtype=torch.int32)
            elif _computed(key):
                run[_storage_name(key)] = run[f"next_{key[1]}"][-1].expand(n).clone()
        return run

    @property
    def num_pending(self) -> int:
        return sum(chunk["action"].shape[0] for chunks in self.pending for chunk in chunks)

    # ------------------------------------------------------------------ sample side
    def chains(self, rows: TensorDictBase) -> torch.Tensor:
        """Frame serials of each row's observation stack and next frame (-1 rows: overwritten)."""
        next_serial = rows["obs_serial"] + rows["next_offset"].to(torch.int64)
        return self.frames.stack_serials(next_serial, self.frame_stack)

    def intact(self, rows: TensorDictBase) -> torch.Tensor:
        """Bool [N]: rows whose frames are all still in the ring."""
        return self.frames.valid(self.chains(rows))

    def forward(self, rows: TensorDictBase) -> TensorDict:
        return self.assemble(rows, self.chains(rows))

    def assemble(self, rows: TensorDictBase, chains: torch.Tensor) -> TensorDict:
        """:meth:`forward` with the rows' frame chains already known (the sampler computed them)."""
        frames = self.frames.frames(chains)  # [N, frame_stack + 1, *obs_shape]
        if self.frame_stack == 1:
            obs, nxt = frames[:, 0], frames[:, 1]
        else:
            obs, nxt = frames[:, :-1], frames[:, 1:]
        nxt_td = {k: rows[k].clone() for k in _FLAGS}
        nxt_td.update(observation=nxt, option_reward=rows["option_reward"].clone(),
                      reward=rows["reward"].clone())
        out = TensorDict(
            {
                "observation": obs,
                "action": rows["action"].to(torch.int64),
                "head": rows["head"].to(torch.int64),
                "option_eval": rows["option_eval"].clone(),
                "mc_return": rows["mc_return"].clone(),
                "next": TensorDict(nxt_td, rows.batch_size),
            },
            rows.batch_size,
        )
        index = rows.get("index", None)
        if index is not None:
            out.set("index", index.clone())
        for key in self.extra_keys:
            out.set(key, rows[_storage_name(key)].to(torch.int64))
        return out.to(self.device)

    # ------------------------------------------------------------------ state
    def streams_state(self) -> dict:
        """The frame ring and each stream's position and pending run (not ``nn.Module`` state: the
        transform has no parameters, and TorchRL's replay state keeps this out of its storage)."""
        return {"frames": self.frames.state_dict(), "last_serial": list(self.last_serial),
                "pending": [[dict(chunk) for chunk in chunks] for chunks in self.pending]}

    def load_streams_state(self, state: dict) -> None:
        self.frames.load_state_dict(state["frames"])
        self.last_serial = list(state["last_serial"])
        self.pending = [[dict(chunk) for chunk in chunks] for chunks in state["pending"]]


def _head_named_head(state: dict) -> dict:
    """``state`` with the stored ``option`` column (the Q-head index, named so before 2026-12-18)
    renamed ``head``, in the transition rows and the pending runs."""
    storage = state["transitions"]["_storage"]
    rows = storage.get("_storage")
    if not isinstance(rows, dict) or "option" not in rows:
        return state
    rows = TensorDict().load_state_dict(rows, strict=False).rename_key_("option", "head").state_dict()
    transitions = {**state["transitions"], "_storage": {**storage, "_storage": rows}}
    pending = [[{("head" if k == "option" else k): v for k, v in chunk.items()} for chunk in chunks]
               for chunks in state["pending"]]
    return {**state, "transitions": transitions, "pending": pending}


class IntactSampler(RandomSampler):
    """TorchRL's uniform sampler, with a redraw of the rows whose frames the ring has overwritten.

    Why: the frame ring and the row storage wrap at different times (an episode start writes one
    more frame), so the oldest rows can lose their first frames before they are overwritten.
    """

    def __init__(self, codec: OptionRunTransform, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.codec = codec
        self.generator = generator
        #: (index, rows, frame chains) of the last draw: the buffer's direct sample assembles them
        #: without reading the rows again
        self.last_draw: tuple | None = None

    def sample(self, storage, batch_size: int, prefix: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
        """``batch_size`` storage rows drawn uniformly; with ``prefix``, those rows open the draw
        and only the rest is drawn (a prefix row whose frames are gone is redrawn like any other)."""
        head = 0 if prefix is None else prefix.numel()
        if batch_size > head:
            index, info = super().sample(storage, batch_size - head)
            if head:
                index = torch.cat([prefix.to(index.dtype), index])
        else:
            index, info = prefix.to(torch.int64).clone(), {}
        rows = storage.get(index)
        chains = self.codec.chains(rows)
        for _ in range(_MAX_REDRAWS):
            bad = (~self.codec.frames.valid(chains)).nonzero().squeeze(-1)
            if bad.numel() == 0:
                break
            redraw = super().sample(storage, bad.numel())[0]
            index[bad] = redraw
            fresh = storage.get(redraw)
            rows[bad] = fresh
            chains[bad] = self.codec.chains(fresh)
        else:
            index = self._intact_draw(storage, batch_size)
            rows = storage.get(index)
            chains = self.codec.chains(rows)
        self.last_draw = (index, rows, chains)
        return index, info

    def _intact_draw(self, storage, batch_size: int) -> torch.Tensor:
        """Rare (tiny frame ring): draw among the rows that are still intact."""
        intact = self.codec.intact(storage[: len(storage)]).nonzero().squeeze(-1)
        if intact.numel() == 0:
            raise RuntimeError(
                "OptionReplayBuffer.sample: no stored transition has all its frames intact; "
                f"frame_capacity={self.codec.frames.capacity} is too small for the buffer's capacity"
            )
        return intact[torch.randint(intact.numel(), (batch_size,), generator=self.generator)]


class OptionReplayBuffer(TensorDictReplayBuffer):
    """Replay of option-tagged transitions; frames stored once, returns computed per option run.

    Args:
        capacity: number of transitions kept (ring buffer).
        obs_shape: shape of ONE stored frame: ``(84, 84)`` for Atari, ``(6, H, W)`` for grid planes.
            Incoming observations may be a single frame or a ``[frame_stack, *obs_shape]`` stack
            whose last frame is the new one.
        frame_stack: frames per sampled observation (1 returns the single frame, no stack dim).
        gamma: discount of the Monte-Carlo return.
        num_envs: number of interleaved env streams B in ``[B, T]`` batches.
        storage: ``"memory"`` or ``"memmap"`` (files under ``scratch_dir``).
        scratch_dir: folder for memmap files.
        batch_size: default sample size.
        device: device of sampled TensorDicts.
        reward_key: reward summed into ``mc_return``.
        done_key: terminal flag for L0 (also ends the return).
        end_keys: flags that end an option run (the return sum stops there). An episode end
            (``("next","done")``) always ends the run too.
        seed: seed of the sampling generator.
        extra_keys: integer columns copied from the batch, stored as int32 and returned by
            ``sample`` under the same keys (root names or ``("next", name)``). Two kinds are
            computed when the option run ends instead (a relabelled Monte-Carlo return needs
            them): ``"run_steps_left"``, the steps after this transition until the run's end
            (0 for the last), and ``("run_end", name)``, the run's last ``("next", name)``
            (which must be an extra key too).
        frame_capacity: frame-ring slots; default ``capacity + capacity // 128 + num_envs * (frame_stack + 1)``
            (room for the extra final frame of each episode).
        obs_dtype: dtype of the observations (``uint8`` for pixels and grid planes; a float
            observation is stored as float). ``extend`` refuses another dtype.

    ``extend`` returns the storage rows written (TorchRL's convention): those of the option runs
    that ended in the batch; a run still going is held back (:attr:`num_pending`).

    Example:
        >>> rb = OptionReplayBuffer(capacity=1000, obs_shape=(84, 84), frame_stack=4)
        >>> rb.extend(batch)                # [T] or [B, T] TensorDict from the collector
        >>> sample = rb.sample()            # [32]: observation u8[32, 4, 84, 84], mc_return, ...
    """

    def __init__(
        self,
        capacity: int = 1_000_000,
        obs_shape: Sequence[int] = (84, 84),
        frame_stack: int = 1,
        gamma: float = 0.99,
        num_envs: int = 1,
        storage: str = "memory",
        scratch_dir: str | Path | None = None,
        batch_size: int = 32,
        device: str | torch.device = "cpu",
        reward_key: NestedKey = ("next", "option_reward"),
        done_key: NestedKey = ("next", "option_done"),
        end_keys: Sequence[NestedKey] = (
            ("next", "option_done"),
            ("next", "option_truncated"),
            ("next", "done"),
        ),
        seed: int | None = None,
        frame_capacity: int | None = None,
        extra_keys: Sequence[NestedKey] = (),
        obs_dtype: torch.dtype = torch.uint8,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"OptionReplayBuffer: capacity must be >= 1, got {capacity}")
        if frame_stack < 1:
            raise ValueError(f"OptionReplayBuffer: frame_stack must be >= 1, got {frame_stack}")
        if num_envs < 1:
            raise ValueError(f"OptionReplayBuffer: num_envs must be >= 1, got {num_envs}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"OptionReplayBuffer: gamma must be in [0, 1], got {gamma}")
        if obs_dtype not in (torch.uint8, torch.bool, torch.float16, torch.bfloat16, torch.float32, torch.float64):
            raise TypeError(f"OptionReplayBuffer: obs_dtype must be uint8, bool or a float dtype, got {obs_dtype}")
        extra_keys = _as_keys(extra_keys)
        names = [_storage_name(k) for k in extra_keys]
        if len(set(names)) != len(names) or set(names) & set(_STORED):
            raise ValueError(f"OptionReplayBuffer: extra_keys {extra_keys} repeat a key or clash "
                             f"with a stored column ({', '.join(_STORED)})")
        for key in extra_keys:
            if _computed(key) and key != STEPS_LEFT and ("next", key[1]) not in extra_keys:
                raise ValueError(f"OptionReplayBuffer: extra key {key!r} needs ('next', {key[1]!r}) "
                                 "among extra_keys")
        if storage not in ("memory", "memmap"):
            raise ConfigError(f"OptionReplayBuffer: storage must be 'memory' or 'memmap', got {storage!r}")
        scratch = Path(scratch_dir) if scratch_dir is not None else None
        if storage == "memmap" and scratch is None:
            raise ValueError("OptionReplayBuffer: storage='memmap' needs a scratch_dir")
        capacity = int(capacity)
        if frame_capacity is None:
            frame_capacity = capacity + capacity // 128 + num_envs * (frame_stack + 1)
        frames = FrameRing(frame_capacity, tuple(int(d) for d in obs_shape), storage=storage, dtype=obs_dtype,
                           scratch_dir=None if scratch is None else scratch / "frames")
        codec = OptionRunTransform(frames, frame_stack=frame_stack, gamma=gamma, num_envs=num_envs,
                                   reward_key=reward_key, done_key=done_key, end_keys=end_keys,
                                   extra_keys=extra_keys, device=device)
        generator = torch.Generator().manual_seed(seed) if seed is not None else None
        rows = (LazyTensorStorage(capacity) if storage == "memory"
                else LazyMemmapStorage(capacity, scratch_dir=str(scratch / "transitions")))
        super().__init__(storage=rows, sampler=IntactSampler(codec, generator), transform=codec,
                         batch_size=int(batch_size), generator=generator)
        self.codec = codec
        self.capacity, self.storage_kind = capacity, storage
        self.obs_shape, self.frame_stack, self.num_envs = codec.obs_shape, codec.frame_stack, codec.num_envs
        self.gamma, self.device, self.extra_keys = codec.gamma, codec.device, extra_keys
        self._generator = generator

    @property
    def frames(self) -> FrameRing:
        """The ring that holds every stored frame once."""
        return self.codec.frames

    # ------------------------------------------------------------------ writing
    def add(self, data: TensorDictBase) -> torch.Tensor:
        """One step (``[]``, or ``[num_envs]``): :meth:`extend` with a one-step batch."""
        return self.extend(data.unsqueeze(-1))

    @property
    def num_pending(self) -> int:
        """Transitions waiting for their option to end."""
        return self.codec.num_pending

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        """Committed transitions held (pending, unfinished option runs are not counted)."""
        return len(self.storage)

    def sample(self, batch_size: int | None = None, return_info: bool = False, include_info=None, *,
               include: TensorDictBase | None = None, include_index: torch.Tensor | None = None, **kwargs):
        """Draw transitions uniformly, rebuilding stacks and next frames.

        ``include``: stored rows (from :meth:`intact_rows`) that open the batch; the rest is
        drawn uniformly, and all are assembled at once. ``include_index``: storage rows that open
        the batch, read with the uniform rows in one pass; one whose frames have been overwritten
        is replaced by a uniform draw (the batch's ``index`` tells). The draw calls the sampler, the storage
        and the transforms directly, without TorchRL's locks and counters (~1/3 of its time), so
        it gives the batch ``TensorDictReplayBuffer.sample`` gives from the same generator state;
        ``fast_paths.ENABLED = False``, ``return_info`` or ``wait`` take TorchRL's own ``sample``.
        """
        bs = self.batch_size if batch_size is None else int(batch_size)
        if len(self) == 0:
            raise RuntimeError("OptionReplayBuffer.sample: no committed transitions yet")
        given = include is not None or include_index is not None
        if include is not None and include_index is not None:
            raise ValueError("OptionReplayBuffer.sample: pass include or include_index, not both")
        if not (given or fast_paths.ENABLED) or return_info or include_info is not None or kwargs:
            if given:
                raise ValueError("OptionReplayBuffer.sample: include takes no return_info / include_info / wait")
            return super().sample(bs, return_info, include_info, **kwargs)
        if include_index is not None:
            include_index = torch.as_tensor(include_index, dtype=torch.int64).reshape(-1)
        n_included = include.shape[0] if include is not None else (0 if include_index is None else include_index.numel())
        if n_included > bs:
            raise ValueError(f"OptionReplayBuffer.sample: {n_included} included rows exceed the batch of {bs}")
        head = n_included if include is not None else 0  # rows read before the draw
        rows = chains = None
        if bs > head:  # include_index rows are read with the draw, as its first rows
            self.sampler.sample(self.storage, bs - head, prefix=include_index)
            index, rows, chains = self.sampler.last_draw
            rows.set("index", index)
        if head:
            included = include.select(*rows.keys(True, True)) if rows is not None else include
            own = self.codec.chains(included)
            rows, chains = (included, own) if rows is None else (torch.cat([included, rows]), torch.cat([own, chains]))
        out = self.codec.assemble(rows, chains)
        for transform in islice(self.transform, 1, None):  # those appended after the codec
            out = transform(out)
        return out

    def intact_rows(self, index: torch.Tensor, with_mask: bool = False):
        """The stored rows at storage rows ``index`` (flat stored names, see :meth:`stored_name`,
        plus ``index``), less those whose frames have since been overwritten; with ``with_mask``,
        also which of ``index`` were kept."""
        index = torch.as_tensor(index, dtype=torch.int64).reshape(-1)
        rows = self.storage.get(index)
        rows.set("index", index)
        intact = self.codec.intact(rows)
        return (rows[intact], intact) if with_mask else rows[intact]

    def rows(self, index: torch.Tensor) -> TensorDict:
        """The stored transitions at storage rows ``index`` (as :meth:`sample` gives them), less
        those whose frames have since been overwritten."""
        return self.transform(self.intact_rows(index))

    @staticmethod
    def stored_name(key: NestedKey) -> str:
        """The flat name under which an extra key is stored (``("run_end", "l1_state")`` -> ``run_end_l1_state``)."""
        return _storage_name(key)

    def column(self, name: str) -> torch.Tensor:
        """Stored column ``name`` (flat storage name, e.g. ``"run_end_l1_state"``) of the committed rows."""
        return torch.as_tensor(self.storage[: len(self)].get(name))

    def heads_present(self) -> torch.Tensor:
        """Distinct Q-head indices among committed transitions."""
        if len(self) == 0:
            return torch.zeros(0, dtype=torch.int64)
        return torch.unique(self.column("head").long())

    def nbytes(self) -> int:
        """Bytes of the tensors :meth:`state_dict` saves: the written frame-ring slots, the
        committed transition rows and the pending ones. It grows with the data, not with the
        capacity (all of it once the rings are full); the agents compare it with
        ``checkpoint.replay_max_bytes``."""
        total = self.frames.state_nbytes()
        if len(self) > 0:
            row = self.storage[:1]  # bytes of one row, times the rows saved
            total += len(self) * sum(t.numel() * t.element_size() for t in row.values(True, True))
        total += sum(t.numel() * t.element_size()
                     for chunks in self.codec.pending for chunk in chunks for t in chunk.values())
        return total

    # ------------------------------------------------------------------ checkpoints
    def _config(self) -> dict:
        return {"capacity": self.capacity, "obs_shape": self.obs_shape, "frame_stack": self.frame_stack,
                "num_envs": self.num_envs, "frame_capacity": self.frames.capacity,
                "extra_keys": self.extra_keys}

    def state_dict(self) -> dict:
        """The buffer's state, trimmed to the data: TorchRL's replay state with its storage cut to
        the ``len(self)`` committed rows (rows ``0 .. len - 1``: the whole storage once the ring
        has wrapped), the frame ring's written slots, the streams' pending runs."""
        transitions = super().state_dict()
        storage = transitions["_storage"]
        n = len(self)
        if storage["initialized"]:
            # clone: a view of the rows would save the whole preallocated column
            rows = self.storage[:n].clone()
            transitions = {**transitions, "_storage": {**storage, "_storage": rows.state_dict()}}
        return {
            "transitions": transitions,
            "transition_rows": n,  # rows saved in transitions' storage (absent: all capacity rows)
            **self.codec.streams_state(),
            "config": {**self._config(), "extra_keys": list(self.extra_keys)},
        }

    def _padded_storage(self, storage: dict, rows: int) -> dict:
        """TorchRL's storage state with the ``rows`` saved rows put back into ``capacity`` rows
        (the storage is preallocated: the writer writes past the rows saved)."""
        saved = TensorDict().load_state_dict(storage["_storage"], strict=False)
        if saved.batch_size[:1] != torch.Size([rows]):
            raise ValueError(
                f"OptionReplayBuffer.load_state_dict: checkpoint holds {tuple(saved.batch_size)} "
                f"transition rows, its transition_rows says {rows}"
            )
        full = saved.apply(lambda t: t.new_zeros((self.capacity, *t.shape[1:])),
                           batch_size=[self.capacity])
        full[:rows] = saved
        return {**storage, "_storage": full.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Loads :meth:`state_dict`, trimmed or not (checkpoints written before the state was
        trimmed hold every preallocated row and slot; before 2026-12-18 the head column was
        named ``option``)."""
        state = _head_named_head(state)
        cfg = state["config"]
        cfg = {**cfg, "extra_keys": _as_keys(cfg.get("extra_keys", ()))}  # older checkpoints: none
        for key, value in self._config().items():
            saved = tuple(cfg[key]) if isinstance(value, tuple) else cfg[key]
            if saved != value:
                raise ValueError(
                    f"OptionReplayBuffer.load_state_dict: checkpoint {key}={cfg[key]} "
                    f"does not match this buffer's {key}={value}"
                )
        transitions = {**state["transitions"], "_batch_size": self.batch_size}
        storage = transitions["_storage"]
        if "transition_rows" in state and storage["initialized"]:
            transitions["_storage"] = self._padded_storage(storage, int(state["transition_rows"]))
        super().load_state_dict(transitions)
        rng = transitions.get("_rng")
        if rng is not None:
            # TorchRL restores its generator as a new object: share ours again (the sampler's
            # intact draw uses it too), at the saved state
            if self._generator is None:
                self._generator = torch.Generator()
            self._generator.set_state(rng[0])
            self.set_rng(self._generator)
            self.sampler.generator = self._generator
        self.codec.load_streams_state(state)

    def dumps(self, path) -> None:
        """TorchRL's ``dumps`` (rows, sampler, writer) plus the frame ring and pending runs."""
        super().dumps(path)
        torch.save({**self.codec.streams_state(), "config": self._config()}, Path(path) / "option_runs.pt")

    def loads(self, path) -> None:
        """Loads :meth:`dumps`."""
        super().loads(path)
        self.codec.load_streams_state(torch.load(Path(path) / "option_runs.pt", weights_only=False))
