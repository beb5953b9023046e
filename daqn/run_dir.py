"""Opening a run directory: every check before the first byte is written.

A launch that is refused (another process holds the directory, it holds another run, the
checkpoint is damaged, a resume would change the run, a value is out of its domain) leaves the
directory byte-identical, so ``daqn-plot`` and the next resume see what was there. Hydra is told
not to write its ``.hydra/`` files (``hydra.output_subdir: null`` in ``conf/config.yaml``) and its
log file opens on the first record (``delay``); :func:`open_run` writes ``.hydra/`` once the
checks pass.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from daqn.checkpoint import Checkpointer
from daqn.config import ConfigError, resume_differences, validate
from daqn.errors import UsageError
from daqn.logging import METRICS_FILE

LOCK_NAME = ".daqn.lock"
HYDRA_SUBDIR = ".hydra"
MAX_LISTED_DIFFERENCES = 12


class RunDirError(UsageError):
    """The run directory cannot be used as asked (busy, holds another run, not writable)."""


class RunDirLock:
    """An exclusive ``flock`` on ``RUN_DIR/.daqn.lock``, held while the run trains.

    Why a lock and not a marker file: the kernel drops it when the process ends, SIGKILL
    included, so a killed run never leaves a stale lock. The holder writes its pid, host and
    start time into the file once its checks pass; a refused process only reads them.
    """

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as err:
                raise RunDirError(f"cannot use run directory {self.path.parent}: {err.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                raise RunDirError(f"run directory {self.path.parent} is in use by {self.holder()}; "
                                  "wait for it to finish or stop it first") from None
            # the file may have been replaced between open and flock: lock the one at the path
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
                return
            os.close(fd)

    def holder(self) -> str:
        try:
            info = json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            info = {}
        if not info:
            return "another process (starting up)"
        return f"pid {info.get('pid')} on {info.get('host')} (since {info.get('since')})"

    def write_holder(self) -> None:
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, (json.dumps(info) + "\n").encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def metrics_rows(run_dir: Path) -> int:
    """Data rows of ``RUN_DIR/metrics.csv`` (lines after the header; any bytes, a damaged file too)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return 0
    return sum(1 for line in path.read_bytes().split(b"\n")[1:] if line.strip())


@dataclass
class OpenedRun:
    """A run directory that passed its checks and is locked; ``state`` is the checkpoint to
    resume from (None: start at frame 0). Nothing is written into it before :meth:`commit`
    (the caller builds its env and agent first: a bad map is refused like a bad value)."""

    run_dir: Path
    lock: RunDirLock
    lock_created: bool
    checkpointer: Checkpointer
    state: dict | None
    committed: bool = False

    def commit(self, cfg: DictConfig) -> None:
        """Record the holder in the lock and write ``.hydra/``: from here on the run writes."""
        self.lock.write_holder()
        write_hydra_files(cfg, self.run_dir)
        self.checkpointer.remove_stale()
        self.committed = True

    def close(self) -> None:
        if not self.committed and self.lock_created:  # leave no trace of a refused launch
            self.lock.path.unlink(missing_ok=True)
        self.lock.release()


def _check_resume(cfg: DictConfig, run_dir: Path, ckpt: Checkpointer, fresh: bool) -> dict | None:
    """The checkpoint to resume from; None when the run was killed before its first one.
    ``fresh``: nothing of a run is in ``run_dir`` (no lock, no ``.hydra/``): nothing to resume."""
    if not ckpt.exists():
        rows = metrics_rows(run_dir)
        if ckpt.previous_path.exists():
            ckpt.load()  # raises, describing the earlier checkpoint
        if rows:
            raise RunDirError(
                f"resume=true but {run_dir} has {rows} rows in {METRICS_FILE} and no checkpoint: resuming "
                f"would start at frame 0 and drop them. Move {METRICS_FILE} away to start over in this directory"
            )
        if fresh:
            raise RunDirError(f"resume=true but {run_dir} holds no run; point hydra.run.dir at the run to resume")
        return None
    state = ckpt.load()
    differences = resume_differences(state.get("config", {}), cfg)
    if differences:
        shown = differences[:MAX_LISTED_DIFFERENCES]
        more = len(differences) - len(shown)
        raise ConfigError(
            f"resume=true would change the run in {run_dir}; these keys differ from its checkpoint "
            f"(saved -> requested): {'; '.join(shown)}{f'; and {more} more' if more else ''}. "
            "Resume with the run's own values, or start a new run directory"
        )
    return state


def _check_new(run_dir: Path, ckpt: Checkpointer) -> None:
    rows = metrics_rows(run_dir)
    if rows or ckpt.exists() or ckpt.previous_path.exists():
        held = f"{rows} metrics rows" if rows else "a checkpoint"
        raise RunDirError(f"{run_dir} already holds a run ({held}); pass resume=true to continue it "
                          "or choose another hydra.run.dir")


def write_hydra_files(cfg: DictConfig, run_dir: Path) -> None:
    """The ``.hydra/`` files Hydra would have written (config, hydra config, overrides)."""
    from hydra.core.hydra_config import HydraConfig

    folder = Path(run_dir) / HYDRA_SUBDIR
    folder.mkdir(exist_ok=True)
    (folder / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    if HydraConfig.initialized():
        (folder / "hydra.yaml").write_text(OmegaConf.to_yaml(HydraConfig.instance().cfg))
        (folder / "overrides.yaml").write_text(OmegaConf.to_yaml(HydraConfig.get().overrides.task))


def open_run(cfg: DictConfig, run_dir: str | os.PathLike) -> OpenedRun:
    """Validate ``cfg``, lock ``run_dir`` and check it can hold this run; only then write.

    Raises :class:`~daqn.errors.UsageError` subclasses, with the directory as it was.
    """
    run_dir = Path(run_dir)
    validate(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not os.access(run_dir, os.W_OK | os.X_OK):
        raise RunDirError(f"run directory {run_dir} is not writable")
    lock = RunDirLock(run_dir)
    lock_created = not lock.path.exists()
    lock.acquire()
    opened = OpenedRun(run_dir=run_dir, lock=lock, lock_created=lock_created,
                       checkpointer=Checkpointer(run_dir), state=None)
    try:
        fresh = lock_created and not (run_dir / HYDRA_SUBDIR).exists()
        ckpt = opened.checkpointer
        opened.state = _check_resume(cfg, run_dir, ckpt, fresh) if cfg.resume else _check_new(run_dir, ckpt)
    except BaseException:
        opened.close()
        raise
    return opened
