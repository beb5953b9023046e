"""Atomic checkpoints: a run killed at any moment leaves either the old or the new file, never half."""
from __future__ import annotations

import os
import random
import signal
from pathlib import Path
from typing import Any

import numpy as np
import torch

CHECKPOINT_NAME = "checkpoint.pt"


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


def save_atomic(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file in the same folder, fsync it, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load(path: str | os.PathLike) -> Any:
    return torch.load(path, map_location="cpu", weights_only=False)


def load_run(path: str | os.PathLike) -> tuple[Path, Any]:
    """``(checkpoint path, checkpoint)`` of a run directory or a checkpoint file (the tools' input);
    ``FileNotFoundError`` names the path when there is none."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return path, load(path)


def load_run_or_exit(parser, path: str | os.PathLike) -> tuple[Path, Any]:
    """:func:`load_run` for a command-line tool: no checkpoint there is the tool's usage error."""
    try:
        return load_run(path)
    except FileNotFoundError as err:
        parser.error(str(err))


class Checkpointer:
    """Writes ``RUN_DIR/checkpoint.pt`` atomically; stale temporary files are removed on start."""

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / CHECKPOINT_NAME
        for stale in self.run_dir.glob(f".{CHECKPOINT_NAME}.tmp-*"):
            stale.unlink(missing_ok=True)

    def exists(self) -> bool:
        return self.path.exists()

    def save(self, state: dict) -> Path:
        return save_atomic(state, self.path)

    def load(self) -> dict:
        if not self.path.exists():
            raise FileNotFoundError(
                f"resume=true but no checkpoint at {self.path}; point hydra.run.dir at the run to resume"
            )
        return load(self.path)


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
