"""OptionReplayBuffer: option-tagged replay with frames stored once and Monte-Carlo returns.

Why (paper, "Low Level Learner"): every L0 option head is trained with Double DQN mixed with a
Monte-Carlo return (Ostrovski et al. 2017) from one shared replay. So the buffer must (1) know
each transition's option, (2) hold an option's transitions until the option ends so the return
``R_t = r_t + gamma R_{t+1}`` (ending at the option's end) is known, and (3) fit ~1M Atari
transitions: frames are kept once in a :class:`~daqn.agents.frame_storage.FrameRing` and stacks
/ next observations are rebuilt at sample time.

Transition metadata lives in a TorchRL :class:`~torchrl.data.TensorDictReplayBuffer`
(``LazyTensorStorage`` or ``LazyMemmapStorage``, round-robin writer, uniform ``RandomSampler``:
the paper's replay). Sampled transitions whose frames have been overwritten by the frame ring are
rejected and redrawn, so a stale frame is never returned.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from daqn import fast_paths
from daqn.agents.frame_storage import FrameRing
from daqn.errors import ConfigError

__all__ = ["OptionReplayBuffer", "discounted_returns"]

NestedKey = str | tuple[str, ...]

# Flags copied from ("next", name) into storage, stored as bool [1].
_FLAGS = ("option_done", "option_truncated", "terminated", "truncated", "done")
# Stored columns with a trailing [1] (TorchRL reward / done convention).
_COLUMNS_1 = (*_FLAGS, "option_reward", "reward", "mc_return")
_MAX_REDRAWS = 16
# Columns the buffer always stores (extra keys may not reuse these names).
_STORED = (*_COLUMNS_1, "action", "option", "option_eval", "obs_serial", "next_offset", "index")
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


class OptionReplayBuffer:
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
    ) -> None:
        if capacity < 1:
            raise ValueError(f"OptionReplayBuffer: capacity must be >= 1, got {capacity}")
        if frame_stack < 1:
            raise ValueError(f"OptionReplayBuffer: frame_stack must be >= 1, got {frame_stack}")
        if num_envs < 1:
            raise ValueError(f"OptionReplayBuffer: num_envs must be >= 1, got {num_envs}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"OptionReplayBuffer: gamma must be in [0, 1], got {gamma}")
        self.capacity = int(capacity)
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.frame_stack = int(frame_stack)
        self.gamma = float(gamma)
        self.num_envs = int(num_envs)
        self.batch_size = int(batch_size)
        self.device = torch.device(device)
        self.reward_key = reward_key
        self.done_key = done_key
        self.end_keys = tuple(end_keys)
        self.extra_keys = _as_keys(extra_keys)
        names = [_storage_name(k) for k in self.extra_keys]
        if len(set(names)) != len(names) or set(names) & set(_STORED):
            raise ValueError(f"OptionReplayBuffer: extra_keys {self.extra_keys} repeat a key or clash "
                             f"with a stored column ({', '.join(_STORED)})")
        for key in self.extra_keys:
            if _computed(key) and key != STEPS_LEFT and ("next", key[1]) not in self.extra_keys:
                raise ValueError(f"OptionReplayBuffer: extra key {key!r} needs ('next', {key[1]!r}) "
                                 "among extra_keys")
        self.storage_kind = storage
        if frame_capacity is None:
            frame_capacity = capacity + capacity // 128 + num_envs * (frame_stack + 1)
        scratch = Path(scratch_dir) if scratch_dir is not None else None
        if storage == "memory":
            transitions = LazyTensorStorage(self.capacity)
        elif storage == "memmap":
            if scratch is None:
                raise ValueError("OptionReplayBuffer: storage='memmap' needs a scratch_dir")
            transitions = LazyMemmapStorage(self.capacity, scratch_dir=str(scratch / "transitions"))
        else:
            raise ConfigError(
                f"OptionReplayBuffer: storage must be 'memory' or 'memmap', got {storage!r}"
            )
        self._generator = torch.Generator().manual_seed(seed) if seed is not None else None
        self._rb = TensorDictReplayBuffer(
            storage=transitions, sampler=RandomSampler(), generator=self._generator,
        )
        self._frames = FrameRing(
            frame_capacity, self.obs_shape, storage=storage,
            scratch_dir=None if scratch is None else scratch / "frames",
        )
        # Serial of each stream's current observation frame; -1 = stream at an episode start.
        self._last_serial = [-1] * self.num_envs
        # Per stream: chunks of stored-dtype columns ([n] tensors) waiting for the option end.
        self._pending: list[list[dict[str, torch.Tensor]]] = [[] for _ in range(self.num_envs)]

    # ------------------------------------------------------------------ writing
    def extend(self, batch: TensorDictBase) -> int:
        """Add a ``[T]`` (one env) or ``[B, T]`` batch; returns the number of transitions committed."""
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
            return 0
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
                self._pending[env].append({k: v[start:].clone() for k, v in row.items()})
        if not committed:
            return 0
        data = {k: torch.cat([c[k] for c in committed]) for k in committed[0]}
        n = data["obs_serial"].shape[0]
        self._rb.extend(TensorDict(
            {k: (v.unsqueeze(-1) if k in _COLUMNS_1 else v) for k, v in data.items()}, [n]
        ))
        return n

    def _new_frame(self, obs: torch.Tensor, where: str) -> torch.Tensor:
        """Newest frame of each observation in ``obs`` [B, T, ...]."""
        if obs.dtype != torch.uint8:
            raise TypeError(f"OptionReplayBuffer.extend: {where} must be uint8, got {obs.dtype}")
        tail = tuple(obs.shape[2:])
        if tail == self.obs_shape:
            return obs
        if tail == (self.frame_stack, *self.obs_shape):
            return obs[:, :, -1]  # env-side frame stack: only the last frame is new
        raise ValueError(
            f"OptionReplayBuffer.extend: {where} has per-step shape {tail}; expected one frame "
            f"{self.obs_shape} or a stack {(self.frame_stack, *self.obs_shape)}"
        )

    def _column(self, td: TensorDictBase, key: NestedKey, default=None) -> torch.Tensor:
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
        done = self._column(td, ("next", "done")).bool()
        terminated = self._column(td, ("next", "terminated"), done).bool()
        truncated = self._column(td, ("next", "truncated"), done & ~terminated).bool()
        reward = self._column(td, ("next", "reward")).float()
        flags = {
            "done": done,
            "terminated": terminated,
            "truncated": truncated,
            # Baseline without options: the episode is the one "option".
            "option_done": self._column(td, ("next", "option_done"), terminated).bool(),
            "option_truncated": self._column(td, ("next", "option_truncated"), truncated).bool(),
        }
        option_reward = self._column(td, ("next", "option_reward"), reward).float()
        known = {("next", k): v for k, v in flags.items()}
        known[("next", "reward")] = reward
        known[("next", "option_reward")] = option_reward
        ret_reward = known.get(self.reward_key)
        if ret_reward is None:
            ret_reward = self._column(td, self.reward_key).float()
        ends = done.clone()
        for key in (*self.end_keys, self.done_key):
            ends |= known[key] if key in known else self._column(td, key).bool()

        action = self._column(td, "action")
        if action.is_floating_point() or (action < 0).any() or (action > 255).any():
            raise ValueError(
                "OptionReplayBuffer.extend: 'action' must be integer indices in [0, 255] "
                f"(stored as uint8), got dtype {action.dtype}"
            )
        option = self._column(td, "option", torch.zeros(td.shape, dtype=torch.int64))
        if (option < 0).any() or (option > torch.iinfo(torch.int16).max).any():
            raise ValueError("OptionReplayBuffer.extend: 'option' must be in [0, 32767]")
        option_eval = self._column(td, "option_eval", torch.zeros(td.shape, dtype=torch.bool))
        meta = {
            "action": action.to(torch.uint8),
            "option": option.to(torch.int16),
            "option_eval": option_eval.bool(),
            "option_reward": option_reward,
            "reward": reward,
            "ret_reward": ret_reward.float(),
            **flags,
        }
        for key in self.extra_keys:
            if not _computed(key):
                value = self._column(td, key)
                if value.is_floating_point():
                    raise ValueError(f"OptionReplayBuffer.extend: extra key {key!r} must be integer, got {value.dtype}")
                meta[_storage_name(key)] = value.to(torch.int32)
        obs = self._new_frame(td.get("observation"), "observation")
        nxt = self._new_frame(td.get(("next", "observation")), "('next', 'observation')")
        return meta, ends, obs, nxt

    def _write_frames(self, env: int, obs: torch.Tensor, nxt: torch.Tensor, done: torch.Tensor):
        """Write each new frame of one stream once; return (obs serial, next-obs serial) per step."""
        T = done.shape[0]
        last = self._last_serial[env]
        is_start = torch.cat([torch.tensor([last < 0]), done[:-1]])
        starts_cum = torch.cumsum(is_start.long(), 0)
        next_local = torch.arange(T) + starts_cum
        obs_local = next_local - 1
        n = T + int(starts_cum[-1])
        frames = torch.empty(n, *self.obs_shape, dtype=torch.uint8)
        frames[next_local] = nxt
        frames[obs_local[is_start]] = obs[is_start]
        delta = torch.zeros(n, dtype=torch.int64)
        delta[next_local] = 1
        base = self._frames.written
        if not bool(is_start[0]):
            delta[next_local[0]] = base + int(next_local[0]) - last
        self._frames.write(frames, delta)
        obs_serial = base + obs_local
        if not bool(is_start[0]):
            obs_serial[0] = last
        next_serial = base + next_local
        self._last_serial[env] = -1 if bool(done[-1]) else int(next_serial[-1])
        return obs_serial, next_serial

    def _commit(self, env: int, last_chunk: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Close the option run of ``env``: compute mc_return over it and return its rows."""
        chunks = [*self._pending[env], last_chunk]
        self._pending[env] = []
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

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        """Committed transitions held (pending, unfinished option runs are not counted)."""
        return len(self._rb)

    @property
    def num_pending(self) -> int:
        """Transitions waiting for their option to end."""
        return sum(chunk["action"].shape[0] for chunks in self._pending for chunk in chunks)

    def sample(self, batch_size: int | None = None, include: TensorDictBase | None = None) -> TensorDict:
        """Draw transitions uniformly, rebuilding stacks and next frames.

        ``include``: stored rows (from :meth:`intact_rows`) that open the batch; the rest is
        drawn uniformly, and all are assembled at once.
        """
        bs = self.batch_size if batch_size is None else int(batch_size)
        if len(self) == 0:
            raise RuntimeError("OptionReplayBuffer.sample: no committed transitions yet")
        head = 0 if include is None else include.shape[0]
        if head > bs:
            raise ValueError(f"OptionReplayBuffer.sample: {head} included rows exceed the batch of {bs}")
        meta = chains = None
        if bs > head:
            meta = self._draw(bs - head)
            chains = self._chains(meta)
            for _ in range(_MAX_REDRAWS):
                bad = (~self._frames.valid(chains)).nonzero().squeeze(-1)
                if bad.numel() == 0:
                    break
                redraw = self._draw(bad.numel())
                meta[bad] = redraw
                chains[bad] = self._chains(redraw)
            else:  # rare (tiny frame ring): draw only among the transitions that are still intact
                meta, chains = self._sample_intact(bs - head)
        if head:
            included = include.select(*meta.keys(True, True)) if meta is not None else include
            meta = included if meta is None else torch.cat([included, meta])
            chains = self._chains(meta)
        return self._assemble(meta, chains)

    def _draw(self, n: int) -> TensorDictBase:
        """``self._rb.sample(n)`` without its locks and transform plumbing (~1/3 of its time).

        Same public sampler call on the same generator and the same storage rows, so the same
        draws (``fast_paths.ENABLED = False`` takes ``rb.sample``). The buffer is built here with
        a ``RandomSampler`` and no sample unit; a transform or generation tracking takes ``rb.sample``.
        """
        rb = self._rb
        if not fast_paths.ENABLED or len(rb.transform) or getattr(rb.writer, "tracks_generations", False):
            return rb.sample(n)
        storage = rb.storage
        index, _ = rb.sampler.sample(storage, n)
        meta = storage.get(index)
        meta.set("index", index)
        return meta

    def intact_rows(self, index: torch.Tensor) -> TensorDictBase:
        """The stored rows at storage rows ``index`` (flat stored names, see :meth:`stored_name`,
        plus ``index``), less those whose frames have since been overwritten."""
        index = torch.as_tensor(index, dtype=torch.int64).reshape(-1)
        meta = self._rb.storage[index]
        meta.set("index", index)
        return meta[self._frames.valid(self._chains(meta))]

    def rows(self, index: torch.Tensor) -> TensorDict:
        """The stored transitions at storage rows ``index`` (as :meth:`sample` gives them), less
        those whose frames have since been overwritten."""
        meta = self.intact_rows(index)
        return self._assemble(meta, self._chains(meta))

    @staticmethod
    def stored_name(key: NestedKey) -> str:
        """The flat name under which an extra key is stored (``("run_end", "l1_state")`` -> ``run_end_l1_state``)."""
        return _storage_name(key)

    def column(self, name: str) -> torch.Tensor:
        """Stored column ``name`` (flat storage name, e.g. ``"run_end_l1_state"``) of the committed rows."""
        return torch.as_tensor(self._rb.storage[: len(self)].get(name))

    def _sample_intact(self, bs: int) -> tuple[TensorDictBase, torch.Tensor]:
        stored = self._rb.storage[: len(self)]
        chains = self._chains(stored)
        intact = self._frames.valid(chains).nonzero().squeeze(-1)
        if intact.numel() == 0:
            raise RuntimeError(
                "OptionReplayBuffer.sample: no stored transition has all its frames intact; "
                f"frame_capacity={self._frames.capacity} is too small for capacity={self.capacity}"
            )
        pick = intact[torch.randint(intact.numel(), (bs,), generator=self._generator)]
        meta = stored[pick]
        meta["index"] = pick
        return meta, chains[pick]

    def _chains(self, meta: TensorDictBase) -> torch.Tensor:
        next_serial = meta["obs_serial"] + meta["next_offset"].to(torch.int64)
        return self._frames.stack_serials(next_serial, self.frame_stack)

    def _assemble(self, meta: TensorDictBase, chains: torch.Tensor) -> TensorDict:
        frames = self._frames.frames(chains)  # [N, frame_stack + 1, *obs_shape]
        if self.frame_stack == 1:
            obs, nxt = frames[:, 0], frames[:, 1]
        else:
            obs, nxt = frames[:, :-1], frames[:, 1:]
        nxt_td = {k: meta[k].clone() for k in _FLAGS}
        nxt_td.update(
            observation=nxt, option_reward=meta["option_reward"].clone(),
            reward=meta["reward"].clone(),
        )
        out = TensorDict(
            {
                "observation": obs,
                "action": meta["action"].to(torch.int64),
                "option": meta["option"].to(torch.int64),
                "option_eval": meta["option_eval"].clone(),
                "mc_return": meta["mc_return"].clone(),
                "index": meta["index"].clone(),
                "next": TensorDict(nxt_td, meta.batch_size),
            },
            meta.batch_size,
        )
        for key in self.extra_keys:
            out.set(key, meta[_storage_name(key)].to(torch.int64))
        return out.to(self.device)

    def options_present(self) -> torch.Tensor:
        """Distinct option ids among committed transitions."""
        n = len(self)
        if n == 0:
            return torch.zeros(0, dtype=torch.int64)
        return torch.unique(self.column("option").long())

    def nbytes(self) -> int:
        """Bytes of the tensors :meth:`state_dict` saves: the written frame-ring slots, the
        committed transition rows and the pending ones. It grows with the data, not with the
        capacity (all of it once the rings are full); the agents compare it with
        ``checkpoint.replay_max_bytes``."""
        total = self._frames.state_nbytes()
        if len(self._rb) > 0:
            row = self._rb.storage[:1]  # bytes of one row, times the rows saved
            total += len(self._rb) * sum(t.numel() * t.element_size() for t in row.values(True, True))
        total += sum(t.numel() * t.element_size()
                     for chunks in self._pending for chunk in chunks for t in chunk.values())
        return total

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """The buffer's state, trimmed to the data: TorchRL's replay state with its storage cut to
        the ``len(self)`` committed rows (rows ``0 .. len - 1``: the whole storage once the ring
        has wrapped), the frame ring's written slots, the streams' pending runs."""
        transitions = self._rb.state_dict()
        storage = transitions["_storage"]
        n = len(self._rb)
        if storage["initialized"]:
            # clone: a view of the rows would save the whole preallocated column
            rows = self._rb.storage[:n].clone()
            transitions = {**transitions, "_storage": {**storage, "_storage": rows.state_dict()}}
        return {
            "transitions": transitions,
            "transition_rows": n,  # rows saved in transitions' storage (absent: all capacity rows)
            "frames": self._frames.state_dict(),
            "last_serial": list(self._last_serial),
            "pending": [[dict(chunk) for chunk in chunks] for chunks in self._pending],
            "config": {
                "capacity": self.capacity, "obs_shape": self.obs_shape,
                "frame_stack": self.frame_stack, "num_envs": self.num_envs,
                "frame_capacity": self._frames.capacity, "extra_keys": list(self.extra_keys),
            },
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
        trimmed hold every preallocated row and slot)."""
        cfg = state["config"]
        mine = {
            "capacity": self.capacity, "obs_shape": self.obs_shape,
            "frame_stack": self.frame_stack, "num_envs": self.num_envs,
            "frame_capacity": self._frames.capacity, "extra_keys": self.extra_keys,
        }
        cfg = {**cfg, "extra_keys": _as_keys(cfg.get("extra_keys", ()))}  # older checkpoints: none
        for key, value in mine.items():
            saved = tuple(cfg[key]) if isinstance(value, tuple) else cfg[key]
            if saved != value:
                raise ValueError(
                    f"OptionReplayBuffer.load_state_dict: checkpoint {key}={cfg[key]} "
                    f"does not match this buffer's {key}={value}"
                )
        transitions = state["transitions"]
        storage = transitions["_storage"]
        if "transition_rows" in state and storage["initialized"]:
            transitions = {**transitions,
                           "_storage": self._padded_storage(storage, int(state["transition_rows"]))}
        self._rb.load_state_dict(transitions)
        rng = transitions.get("_rng")
        if rng is not None:
            # TorchRL restores its generator as a new object: share ours again (_sample_intact
            # draws from it too), at the saved state
            if self._generator is None:
                self._generator = torch.Generator()
            self._generator.set_state(rng[0])
            self._rb.set_rng(self._generator)
        self._frames.load_state_dict(state["frames"])
        self._last_serial = list(state["last_serial"])
        self._pending = [[dict(chunk) for chunk in chunks] for chunks in state["pending"]]
