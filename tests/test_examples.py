"""The examples run end to end at a tiny budget, and make_agent builds (or refuses) agents."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_example(name: str, *args: str) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / name), *args], capture_output=True,
                          text=True, env=env, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_train_my_env_prints_a_learning_curve():
    out = run_example("train_my_env.py", "--frames", "1500", "--eval-every", "500", "--eval-frames", "200")
    rows = re.findall(r"^frames +(\d+)  eval_reward (\d\.\d+)  l1_states (\d+)", out, re.M)
    assert [int(r[0]) for r in rows] == [500, 1000, 1500], out
    assert int(rows[-1][2]) >= 2  # the planner met several abstract states
    assert "done: goal abstraction, 1500 frames" in out


def test_stock_collector_example_records_options():
    out = run_example("stock_collector.py", "--frames", "1000", "--eval-every", "500", "--eval-frames", "200")
    assert len(re.findall(r"^frames +\d+  eval_reward \d\.\d+  option_runs \d+", out, re.M)) == 2, out
    assert "done: 1000 frames on a stock Collector" in out


def test_make_agent_refuses_what_the_agent_cannot_take():
    import gymnasium as gym
    from torchrl.envs import GymWrapper

    import daqn
    from daqn.envs.factory import wrap_with_abstraction
    from daqn.errors import UsageError

    sys.path.insert(0, str(ROOT / "examples"))
    try:
        from train_my_env import CellInInfo, QuadrantProjection, make_frozen_lake
    finally:
        sys.path.remove(str(ROOT / "examples"))
    env = make_frozen_lake(seed=0)
    with pytest.raises(UsageError, match="unknown preset 'nope'; available: daqn, daqn_paper"):
        daqn.make_agent(env, preset="nope")
    with pytest.raises(UsageError, match="planner.mm"):
        daqn.make_agent(env, **{"planner.mm": 3})
    raw = GymWrapper(gym.make("FrozenLake-v1"), categorical_action_encoding=True)
    with pytest.raises(UsageError, match="wrap_with_abstraction"):
        daqn.make_agent(raw)
    int_obs = wrap_with_abstraction(GymWrapper(CellInInfo(gym.make("FrozenLake-v1")), categorical_action_encoding=True),
                                    QuadrantProjection())
    with pytest.raises(UsageError, match="or uint8 / bool / float vectors and planes for its MLP, but .observation. is torch.int64"):
        daqn.make_agent(int_obs)
    agent = daqn.make_agent(env, planner={"m": 7}, **{"learner.learning_starts": 10})
    assert agent.planner.config["m"] == 7 and agent.learner.learning_starts == 10
    assert agent.planner.config["n_explore"] == 100  # an env of its own: the preset's defaults


def test_conf_dir_is_daqn_trains():
    from daqn.presets import CONF_DIR
    from daqn.train import CONF_DIR as TRAIN_CONF_DIR

    assert CONF_DIR == TRAIN_CONF_DIR


def test_daqn_train_with_a_config_folder_of_your_own(tmp_path):
    """docs/tutorial.md, section 6: daqn-train on the user's env YAML, found through hydra.searchpath."""
    (tmp_path / "my_conf" / "env").mkdir(parents=True)
    (tmp_path / "my_conf" / "env" / "frozen_lake.yaml").write_text(
        "_target_: train_my_env.make_frozen_lake\nname: frozen_lake\nstep_cap: 20\nabstraction: goal\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore",
           "PYTHONPATH": os.pathsep.join([str(ROOT / "examples"), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [sys.executable, "-m", "daqn.train", f"hydra.searchpath=[file://{tmp_path / 'my_conf'}]", "env=frozen_lake",
         "total_frames=600", "eval.every_frames=300", "eval.frames=100", "device=cpu", "progress=false",
         f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "run finished" in proc.stdout and (tmp_path / "run" / "metrics.csv").is_file()
