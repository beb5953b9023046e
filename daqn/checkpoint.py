"""Checkpoints that are atomic, self-checking and kept in two generations.

A run killed at any moment leaves either the old or the new file, never half (a temporary file,
fsync, rename). Each file ends with a 40-byte trailer, ``DAQNSHA2`` and the SHA-256 of what
precedes it, so bytes damaged on disk are found on load instead of being resumed and copied
into every later checkpoint; ``torch.load`` reads the file as it is (zip readers ignore the
trailer). On each save the file it replaces stays beside it as ``checkpoint.prev.pt``, so a
damaged newest file still leaves a good one.
"""
from __future__ import annotations

import hashlib
import os
import random
import signal
from pathlib import Path
from typing import Any

import numpy as np
import torch

from daqn.errors import UsageError

CHECKPOINT_NAME = "checkpoint.pt"
PREVIOUS_NAME = "checkpoint.prev.pt"
TRAILER_MAGIC = b"DAQNSHA2"
TRAILER_SIZE = len(TRAILER_MAGIC) + hashlib.sha256().digest_size
_READ_CHUNK = 1 << 24


class CheckpointCorruptError(UsageError):
    """A checkpoint whose bytes do not match the checksum written with them."""


def rng_state() -> dict:
    """The global RNG states a run depends on (python, numpy, torch)."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


class _HashingWriter:
    """A binary file that hashes what is written through it (``torch.save`` writes sequentially)."""

    def __init__(self, file):
        self.file = file
        self.sha = hashlib.sha256()

    def write(self, data) -> int:
        self.sha.update(data)
        return self.file.write(data)

    def flush(self) -> None:
        self.file.flush()


def _fsync_dir(folder: Path) -> None:
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def save_atomic(obj: Any, path: str | os.PathLike, previous: str | os.PathLike | None = None) -> Path:
    """``torch.save`` + checksum trailer to a temporary file, fsync, then rename over ``path``.

    With ``previous``, the file at ``path`` (if any) is kept there first, as a hard link, so a
    checkpoint exists at ``path`` at every moment.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            writer = _HashingWriter(f)
            torch.save(obj, writer)
            f.write(TRAILER_MAGIC + writer.sha.digest())
            f.flush()
            os.fsync(f.fileno())
        if previous is not None and path.exists():
            keep = path.with_name(f".{Path(previous).name}.tmp-{os.getpid()}")
            keep.unlink(missing_ok=True)
            try:
                os.link(path, keep)
            except OSError:  # a file system without hard links: copy the bytes instead
                keep.write_bytes(path.read_bytes())
            os.replace(keep, previous)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return path


def verify(path: str | os.PathLike) -> bool | None:
    """True: the checksum matches; False: the file is damaged; None: written without a checksum
    (daqn before 2026-12-17). ``FileNotFoundError`` when there is no file."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        if size < TRAILER_SIZE:
            return False
        f.seek(size - TRAILER_SIZE)
        trailer = f.read(TRAILER_SIZE)
        if not trailer.startswith(TRAILER_MAGIC):
            # an old checkpoint ends in its zip directory's end record
            f.seek(max(size - 22 - 0xFFFF, 0))
            return None if b"PK\x05\x06" in f.read() else False
        f.seek(0)
        sha, left = hashlib.sha256(), size - TRAILER_SIZE
        while left:
            chunk = f.read(min(_READ_CHUNK, left))
            if not chunk:
                return False
            sha.update(chunk)
            left -= len(chunk)
    return sha.digest() == trailer[len(TRAILER_MAGIC):]


def load(path: str | os.PathLike, check: bool = True) -> Any:
    """The checkpoint at ``path``; with ``check``, a damaged one raises :class:`CheckpointCorruptError`."""
    if check and verify(path) is False:
        raise CheckpointCorruptError(f"checkpoint {path} is damaged: its bytes do not match its checksum")
    return torch.load(path, map_location="cpu", weights_only=False)


def load_run(path: str | os.PathLike) -> tuple[Path, Any]:
    """``(checkpoint path, checkpoint)`` of a run directory or a checkpoint file (the tools' input);
    ``FileNotFoundError`` names the path when there is none, a damaged file raises
    :class:`CheckpointCorruptError`."""
    path = Path(path)
    if path.is_dir():
        return path / CHECKPOINT_NAME, Checkpointer(path).load()
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return path, load(path)


def load_run_or_exit(parser, path: str | os.PathLike) -> tuple[Path, Any]:
    """:func:`load_run` for a command-line tool: no checkpoint, or a damaged one, is the tool's
    usage error."""
    try:
        return load_run(path)
    except (FileNotFoundError, CheckpointCorruptError) as err:
        parser.error(str(err))


class ReplayInCheckpoints:
    """Whether a periodic checkpoint takes a replay over ``checkpoint.replay_max_bytes``: when
    writing it costs at most ``share`` of the wall time since the last checkpoint that held it,
    judged by how long that one took to write (the first time, it is written to learn that).

    Why: a run killed without its last checkpoint (the machine taken back, a power cut) resumes
    with its L0's data of a few checkpoints ago instead of an empty replay, while the writes
    stay a bounded share of the run: a grid world's 0.8 GB goes into every checkpoint, 4 GB
    (``checkpoint.replay_max_bytes_on_stop``) into one about every ten minutes."""

    def __init__(self, share: float):
        if not 0 <= share < 1:
            raise UsageError(f"checkpoint.replay_time_share must be in [0, 1), got {share}")
        self.share = share
        self.held_at: float | None = None  # when the last checkpoint holding the replay was written
        self.write_seconds: float | None = None  # and how long it took

    def due(self, now: float) -> bool:
        if self.share == 0:
            return False
        if self.write_seconds is None:
            return True
        return self.write_seconds <= self.share * (now - self.held_at)

    def saved(self, now: float, seconds: float, held_replay: bool) -> None:
        """Record a checkpoint written at ``now`` that took ``seconds``."""
        if held_replay:
            self.held_at, self.write_seconds = now, seconds


class Checkpointer:
    """``RUN_DIR/checkpoint.pt``, written atomically, and the one before it, ``checkpoint.prev.pt``."""

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / CHECKPOINT_NAME
        self.previous_path = self.run_dir / PREVIOUS_NAME

    def remove_stale(self) -> None:
        """Delete the temporary files of a save that was killed."""
        for name in (CHECKPOINT_NAME, PREVIOUS_NAME):
            for stale in self.run_dir.glob(f".{name}.tmp-*"):
                stale.unlink(missing_ok=True)

    def exists(self) -> bool:
        return self.path.exists()

    def save(self, state: dict) -> Path:
        return save_atomic(state, self.path, previous=self.previous_path)

    def load(self) -> dict:
        """The newest checkpoint, verified. A damaged one is refused, naming the good one kept
        beside it (if any): nothing is chosen for the user."""
        if not self.path.exists():
            hint = ""
            if self.previous_path.exists():
                hint = f" ({self.previous_path.name} is there: {self._describe_previous()})"
            raise FileNotFoundError(
                f"no checkpoint at {self.path}{hint}; point hydra.run.dir at the run to resume"
            )
        try:
            return load(self.path)
        except CheckpointCorruptError as err:
            raise CheckpointCorruptError(f"{err}. {self._describe_previous()}") from None

    def last_good(self) -> Path | None:
        """The newest of the two files that passes its checksum (or has none to check)."""
        for path in (self.path, self.previous_path):
            if path.exists() and verify(path) is not False:
                return path
        return None

    def _describe_previous(self) -> str:
        if not self.previous_path.exists():
            return "No earlier checkpoint is kept; start the run again in a new directory"
        if verify(self.previous_path) is False:
            return f"The earlier checkpoint {self.previous_path} is damaged too"
        frames = load(self.previous_path, check=False).get("frames")
        return (f"The earlier checkpoint {self.previous_path} (frame {frames}) is intact: move it over "
                f"{self.path.name} to resume from there")


class StopRequest:
    """Turns SIGTERM / SIGINT into a request to stop after the current batch.

    Why: schedulers (SLURM, a preempted cloud node) send SIGTERM and then wait; the loop checks
    :attr:`received` once a batch, writes a last checkpoint and exits, so nothing since the last
    periodic checkpoint is lost. A second signal stops at once (``KeyboardInterrupt``). A signal
    the parent set to be ignored (``nohup``, background jobs and SIGINT) stays ignored; outside
    the main thread no handler can be installed and the context does nothing.

    Example:
        >>> with StopRequest() as stop:
        ...     stop.received is None
        True
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.received: str | None = None
        self._previous: dict = {}

    def __enter__(self) -> "StopRequest":
        for sig in self.SIGNALS:
            if signal.getsignal(sig) is signal.SIG_IGN:
                continue
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread of the interpreter
                pass
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}: stopping without a checkpoint")
        self.received = signal.Signals(signum).name

    @property
    def exit_code(self) -> int:
        """The shell's convention for a process ended by the signal: 128 + its number."""
        return 128 + int(signal.Signals[self.received]) if self.received else 0

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()
