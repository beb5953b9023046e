"""Helpers for tests that run daqn-train through its real command line, in a subprocess."""
import csv
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_SILENT": "true"}


def train_cmd(*overrides) -> list[str]:
    return [sys.executable, "-m", "daqn.train", *overrides]


def daqn_train(*overrides, check: bool = True, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run ``daqn-train OVERRIDES...``; with ``check`` a failure shows the tail of its output."""
    proc = subprocess.run(train_cmd(*overrides), cwd=REPO, env=ENV, capture_output=True, text=True,
                          timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"daqn-train failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def read_metrics(run_dir: Path) -> list[dict]:
    with open(Path(run_dir) / "metrics.csv") as f:
        return list(csv.DictReader(f))


def build_agent(*overrides):
    """``(cfg, env, eval_env, agent)`` built in-process from the Hydra config, as daqn-train does."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from daqn.train import CONF_DIR, build_envs
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose("config", overrides=list(overrides))
    env, eval_env = build_envs(cfg)
    agent = instantiate(cfg.agent, env=env, device="cpu", seed=0, _recursive_=False)
    return cfg, env, eval_env, agent
