"""Every agent through the real CLI on every domain family: a few thousand frames each."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import daqn_train, read_metrics  # noqa: E402


def train(tmp_path, *overrides):
    run_dir = tmp_path / "run"
    proc = daqn_train(*overrides, "progress=false", f"hydra.run.dir={run_dir}")
    # no deprecation notices from TorchRL: what it says will change must not change our runs
    torchrl_notices = [line for line in proc.stderr.splitlines() if "torchrl" in line and "FutureWarning" in line]
    assert not torchrl_notices, torchrl_notices
    return read_metrics(run_dir)


GRID = ["total_frames=2000", "eval.every_frames=1000", "eval.frames=300", "logger.every_frames=500",
        "agent.replay.capacity=5000", "agent.learner.learning_starts=500"]


@pytest.mark.parametrize("agent", ["ddqn", "im"])
@pytest.mark.parametrize("env", ["four_rooms", "toy_mr"])
def test_baselines_run_on_the_grid_worlds(tmp_path, agent, env):
    # max_steps keeps episodes short, so the episode-long "option" ends and learning starts
    rows = train(tmp_path, f"agent={agent}", f"env={env}", "env.max_steps=300", *GRID)
    assert int(rows[-1]["frames"]) >= 2000
    assert any(r["eval_reward"] != "" for r in rows)
    assert any(r["loss"] != "" for r in rows)
    eps = [float(r["epsilon_mean"]) for r in rows]
    assert eps == sorted(eps, reverse=True) and eps[0] < 1.0  # annealing from 1 toward 0.01
    assert int(rows[-1]["rooms_discovered"]) >= 1


@pytest.mark.parametrize("agent", ["daqn", "ddqn", "im"])
def test_every_agent_runs_on_atari_montezuma(tmp_path, agent):
    # 20k emulator frames = 5k agent steps; few updates keep the CPU cost of the CNN small
    rows = train(tmp_path, f"agent={agent}", "env=montezuma", "total_frames=20000" if agent == "daqn"
                 else "total_frames=4000", "env.max_episode_frames=2000", "eval.every_frames=4000",
                 "eval.frames=400", "logger.every_frames=2000", "agent.replay.capacity=6000",
                 "agent.learner.learning_starts=700", "agent.learner.update_every=64")
    assert int(rows[-1]["frames"]) >= (20000 if agent == "daqn" else 4000)
    assert int(rows[-1]["rooms_discovered"]) >= 1
    if agent == "daqn":
        assert int(rows[-1]["l1_states"]) >= 2  # the RAM abstraction moved during the run


def test_daqn_runs_on_atari_venture(tmp_path):
    rows = train(tmp_path, "agent=daqn", "env=venture", "total_frames=20000", "env.max_episode_frames=2000",
                 "eval.every_frames=10000", "eval.frames=400", "logger.every_frames=2000",
                 "agent.replay.capacity=6000", "agent.learner.learning_starts=700", "agent.learner.update_every=64")
    assert int(rows[-1]["frames"]) >= 20000
    assert any(r["eval_reward"] != "" for r in rows) and any(r["loss"] != "" for r in rows)
    assert int(rows[-1]["rooms_discovered"]) >= 1 and int(rows[-1]["l1_states"]) >= 2
