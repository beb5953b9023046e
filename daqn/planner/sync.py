"""PlannerSync: the learner's planner, as the planner copies in a multi-process collector read it.

Why: a ``MultiSyncCollector`` (or ``MultiaSyncCollector``) runs the policy in worker processes,
each with its own copy of the planner. TorchRL's weight sync moves a policy's tensors; the
planner's model is python and numpy, so it travels here instead: the main process, the one L1
learner, records each batch's option runs (``OptionRecorder(planner, episode_ends_only=False)``)
and publishes the planner's state to a file; each worker's ``PlannerPolicy(planner,
record=False, sync=sync)`` reloads it before it next chooses, when it changed. A worker keeps
its own random generator, so the copies do not draw the same tie-breaks as the learner.

Example:
    >>> sync = PlannerSync()
    >>> worker_policy = agent.worker_policy(sync)          # PlannerPolicy(record=False, sync) + L0
    >>> collector = MultiSyncCollector([make_env_fn] * 2, worker_policy, frames_per_batch=200)
    >>> recorder = OptionRecorder(agent.planner, episode_ends_only=False)
    >>> for batch in collector:
    ...     recorder(batch)
    ...     sync.publish(agent.planner)                    # the workers' next choices use it
    ...     collector.update_policy_weights_()             # and the L0 weights, TorchRL's way
    >>> sync.close()
"""
from __future__ import annotations

import os
import pickle
import shutil
import tempfile
from pathlib import Path

from daqn.planner.planner import RMaxPlanner

__all__ = ["PlannerSync"]


class PlannerSync:
    """A file holding the learner's planner state, published by the main process, read by workers.

    Args:
        directory: where the file lives (default: a new temporary directory, removed by
            :meth:`close`). Workers must see the same file system (one machine).
    """

    FILE = "planner.pkl"

    def __init__(self, directory: str | os.PathLike | None = None):
        self._owned = directory is None
        self.directory = Path(tempfile.mkdtemp(prefix="daqn_planner_") if directory is None else directory)
        self.path = self.directory / self.FILE
        self.published = 0  # states published by this object (the main process's count)
        self._published_runs = None  # the planner's option_runs at the last publish
        self._loaded = None  # (inode, mtime, size) of the file a worker loaded last

    def __getstate__(self) -> dict:  # a worker's copy: only where to read
        return {"directory": self.directory, "path": self.path, "_owned": False, "published": 0,
                "_published_runs": None, "_loaded": None}

    def publish(self, planner: RMaxPlanner) -> bool:
        """Write ``planner``'s state for the workers when it changed since the last publish
        (a new option run recorded); returns whether it wrote. Atomic: a worker reads the
        previous state or this one, never a part."""
        if planner.option_runs == self._published_runs and self.path.exists():
            return False
        tmp = self.path.with_name(f"{self.FILE}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            pickle.dump(planner.state_dict(), f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, self.path)
        self._published_runs = planner.option_runs
        self.published += 1
        return True

    def refresh(self, planner: RMaxPlanner) -> bool:
        """Load the published state into ``planner`` (a worker's copy) when it is newer than the
        one loaded last; ``planner``'s own random generator is kept. Returns whether it loaded."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return False
        stamp = (st.st_ino, st.st_mtime_ns, st.st_size)
        if stamp == self._loaded:
            return False
        with open(self.path, "rb") as f:
            state = pickle.load(f)
        planner.load_state_dict({**state, "rng": planner.rng.bit_generator.state})
        self._loaded = stamp
        return True

    def close(self) -> None:
        """Remove the temporary directory this object created (not a directory it was given)."""
        if self._owned:
            shutil.rmtree(self.directory, ignore_errors=True)
