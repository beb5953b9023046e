"""daqn-train through its real command line: loggers, multirun, resume, config errors."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from daqn.checkpoint import load

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import ENV, REPO, daqn_train, read_metrics  # noqa: E402

# A few thousand frames with learning switched on early: seconds, not minutes.
SMALL = [
    "total_frames=2000", "eval.every_frames=1000", "eval.frames=200", "logger.every_frames=500",
    "checkpoint.every_frames=1000", "agent.replay.capacity=5000", "agent.learner.learning_starts=300",
    "progress=false",
]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """One short run logging to every backend at once (the run the tests below inspect)."""
    run_dir = tmp_path_factory.mktemp("cli") / "run"
    proc = daqn_train(*SMALL, "logger.backends=[csv,tensorboard,wandb]", "logger.video=true",
                      "logger.video_frames=40", "eval.greedy=true", f"hydra.run.dir={run_dir}")
    return run_dir, proc


def test_run_writes_metrics_checkpoint_and_graph(finished_run):
    run_dir, proc = finished_run
    rows = read_metrics(run_dir)
    frames = [int(r["frames"]) for r in rows]
    assert frames == sorted(set(frames)) and frames[-1] >= 2000
    for column in ("fps", "rooms_discovered", "l1_states", "l1_options", "epsilon_mean",
                   "explore_options_left", "stranded_runs", "explore_rounds"):
        assert all(r[column] != "" for r in rows), column
    assert int(rows[-1]["explore_rounds"]) >= 1
    assert any(r["eval_reward"] != "" for r in rows) and any(r["eval_reward"] == "" for r in rows)
    # eval.greedy=true: every evaluation also ran with a greedy L0, and only evaluations did
    assert [r["eval_reward_greedy"] != "" for r in rows] == [r["eval_reward"] != "" for r in rows]
    assert any(r["loss"] != "" for r in rows)
    assert int(rows[-1]["l1_states"]) >= 1 and int(rows[-1]["rooms_discovered"]) >= 1
    assert (run_dir / "checkpoint.pt").stat().st_size > 0
    assert (run_dir / "plots" / "abstract_graph.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(run_dir / "metrics.csv") in proc.stdout  # the summary says where things are
    gifs = list((run_dir / "videos").glob("eval_video_*.gif"))
    assert gifs and all(g.read_bytes()[:6] == b"GIF89a" for g in gifs)


@pytest.mark.parametrize("pattern", ["**/events.out.tfevents.*", "**/*.wandb"])
def test_tensorboard_and_offline_wandb_write_their_files(finished_run, pattern):
    run_dir, _ = finished_run
    assert list(run_dir.glob(pattern)), sorted(p.name for p in run_dir.rglob("*"))


def test_planner_report_reads_the_checkpoint(finished_run):
    """``python -m daqn.planner_report RUN_DIR``: the run's planner, its attributes named."""
    run_dir, _ = finished_run
    graph = run_dir.parent / f"{run_dir.name}_graph.png"
    proc = subprocess.run([sys.executable, "-m", "daqn.planner_report", str(run_dir), "--graph", str(graph)], cwd=REPO,
                          env=ENV, capture_output=True, text=True, timeout=300, check=True)
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["graph"] == str(graph) and graph.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ckpt = load(run_dir / "checkpoint.pt")
    assert report["frames"] == ckpt["frames"]
    stats = report["stats"]
    assert stats["l1_states"] == len(ckpt["agent"]["planner"]["model"]["states"]) >= 1
    assert sum(report["states_by"]["room"].values()) == stats["l1_states"]
    # every option run is an explore run or a try of a discovered option
    assert report["explore_runs"] + report["option_tries"] == stats["option_runs"]
    assert 0 <= report["option_tries_past_m"] <= report["option_tries"]
    assert all(e["state"].startswith("room=") for e in report["exploring"])
    missing = subprocess.run([sys.executable, "-m", "daqn.planner_report", str(run_dir / "nope")], cwd=REPO,
                             env=ENV, capture_output=True, text=True, timeout=300)
    assert missing.returncode != 0 and "no checkpoint" in missing.stderr


def test_head_audit_rolls_every_known_head_out_from_every_start_cell(finished_run):
    """``python -m daqn.head_audit RUN_DIR``: one greedy rollout per option and start cell."""
    run_dir, _ = finished_run
    proc = subprocess.run([sys.executable, "-m", "daqn.head_audit", str(run_dir), "--min-tries", "1",
                           "--max-steps", "30", "--max-listed", "1000"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=300,
                          check=True)
    audit = json.loads(proc.stdout.strip().splitlines()[-1])
    tries = load(run_dir / "checkpoint.pt")["agent"]["planner"]["model"]["tries"]
    assert audit["options_audited"] == sum(t >= 1 for t in tries) >= 1
    for option in audit["options"]:
        assert option["cells"] == sum(option["outcomes"].values()) > 0  # Four Rooms: every room has floor
        assert set(option["outcomes"]) <= {"goal", "other", "died", "timeout"}
        assert option["success"] == option["outcomes"].get("goal", 0) / option["cells"]
        weakest = option["weakest_states"]
        assert 1 <= len(weakest) <= 3 and sum(w["cells"] for w in weakest) <= option["cells"]
        assert [w["success"] for w in weakest] == sorted(w["success"] for w in weakest)
        assert min(w["success"] for w in weakest) <= option["success"]  # the weakest is at most the mean
    rates = [o["success"] for o in audit["options"]]
    assert audit["mean_success"] == pytest.approx(sum(rates) / len(rates))
    assert rates == sorted(rates)  # weakest first
    missing = subprocess.run([sys.executable, "-m", "daqn.head_audit", str(run_dir / "nope")], cwd=REPO,
                            env=ENV, capture_output=True, text=True, timeout=300)
    assert missing.returncode != 0 and "no checkpoint" in missing.stderr
    bad = subprocess.run([sys.executable, "-m", "daqn.head_audit", str(run_dir), "--epsilon", "2"], cwd=REPO,
                         env=ENV, capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "--epsilon" in bad.stderr


def evaluate_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "daqn.evaluate", *map(str, args)], cwd=REPO, env=ENV,
                          capture_output=True, text=True, timeout=300)


def test_evaluate_replays_a_checkpoint_under_the_asked_protocol(finished_run):
    """``python -m daqn.evaluate RUN_DIR``: episodes counted, repeatable per seed, bad input named."""
    run_dir, _ = finished_run
    first = evaluate_cli(run_dir, "--epsilon", "0", "--frames", "400", "--seed", "7")
    assert first.returncode == 0, first.stderr[-2000:]
    report = json.loads(first.stdout.strip().splitlines()[-1])
    assert report["frames_trained"] == load(run_dir / "checkpoint.pt")["frames"]
    assert (report["epsilon"], report["eval_frames"], report["eval_seed"]) == (0.0, 400, 7)
    assert report["episodes"] == sum(report["returns"].values())
    if report["episodes"]:
        mean = sum(float(r) * n for r, n in report["returns"].items()) / report["episodes"]
        assert report["mean_return"] == pytest.approx(mean)
    assert 0 <= report["option_successes"] <= report["option_runs"]
    assert sum(row["failures"] for row in report["option_failures"]) <= report["option_runs"] - report["option_successes"]
    again = json.loads(evaluate_cli(run_dir, "--epsilon", "0", "--frames", "400", "--seed", "7")
                       .stdout.strip().splitlines()[-1])
    assert again == report  # the same checkpoint, seed and protocol: the same evaluation
    assert report["acting"] == "no_repeat"  # agent=daqn on a grid world; --acting asks for the other
    other = evaluate_cli(run_dir, "--epsilon", "0", "--frames", "400", "--seed", "7", "--acting", "epsilon_greedy")
    assert json.loads(other.stdout.strip().splitlines()[-1])["acting"] == "epsilon_greedy"
    for bad, named in ((["--epsilon", "1.5"], "--epsilon"), (["--frames", "0"], "--frames")):
        proc = evaluate_cli(run_dir, *bad)
        assert proc.returncode != 0 and named in proc.stderr
    missing = evaluate_cli(run_dir / "nope")
    assert missing.returncode != 0 and "no checkpoint" in missing.stderr


def test_tools_load_checkpoints_written_before_keys_were_added(finished_run, tmp_path):
    """A run saved by another daqn version: missing keys come back at their defaults, retired
    ones are dropped (the run config's, the planner's own config and its model's per-pair run
    counts), and the evaluation is the one of the complete config."""
    import torch

    run_dir, _ = finished_run
    ckpt = load(run_dir / "checkpoint.pt")
    del ckpt["config"]["eval"]["greedy"]
    ckpt["config"]["agent"]["retired_key"] = ckpt["config"]["agent"]["planner"]["retired_switch"] = 3
    planner = ckpt["agent"]["planner"]
    planner["config"]["retired_switch"] = 3
    planner["model"]["pair_tries"] = {(s, 0): 1 for s in range(len(planner["model"]["states"]))}
    torch.save(ckpt, tmp_path / "checkpoint.pt")
    args = ("--epsilon", "0", "--frames", "300", "--seed", "3")
    old, new = evaluate_cli(tmp_path, *args), evaluate_cli(run_dir, *args)
    assert old.returncode == 0, old.stderr[-2000:]
    strip = lambda proc: {k: v for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items() if k != "checkpoint"}
    assert strip(old) == strip(new)
    report = subprocess.run([sys.executable, "-m", "daqn.planner_report", str(tmp_path)], cwd=REPO, env=ENV,
                            capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stderr[-2000:]


def test_saved_run_config_fills_the_schema_of_the_saved_agent():
    from daqn.config import saved_run_config

    daqn = saved_run_config({"agent": {"_target_": "daqn.agents.daqn_agent.DAQNAgent"}, "env": {"name": "toy_mr"}})
    assert daqn.env.max_steps == 10_000 and daqn.eval.greedy is False
    ddqn = saved_run_config({"agent": {"_target_": "daqn.agents.baselines.DDQNAgent", "name": "im"},
                             "env": {"name": "montezuma", "frame_skip": 4}})
    assert ddqn.agent.name == "im" and ddqn.agent.eval_epsilon == 0.01 and "planner" not in ddqn.agent
    assert ddqn.env.single_life is False  # the Atari schema, picked by its frame_skip
    assert "retired" not in saved_run_config({"agent": {"retired": 1}, "env": {}}).agent


def test_resume_continues_the_frame_count_without_duplicate_rows(finished_run):
    run_dir, _ = finished_run
    first = read_metrics(run_dir)
    proc = daqn_train(*[o for o in SMALL if not o.startswith("total_frames")], "total_frames=3000",
                      "resume=true", f"hydra.run.dir={run_dir}")
    assert "resumed" in proc.stdout
    rows = read_metrics(run_dir)
    frames = [int(r["frames"]) for r in rows]
    assert frames == sorted(set(frames)) and frames[-1] >= 3000
    assert rows[: len(first)] == first  # earlier rows kept as they were
    assert int(rows[len(first)]["frames"]) > int(first[-1]["frames"])


def test_running_out_of_heads_stops_cleanly_and_resumes_with_more(tmp_path):
    small = [o for o in SMALL if not o.startswith("total_frames")]
    # two heads: the explore head and the first option's; the second option found stops the run
    proc = daqn_train(*small, "total_frames=4000", "agent.network.head_capacity=2",
                      f"hydra.run.dir={tmp_path}", check=False)
    assert proc.returncode != 0
    assert "agent.network.head_capacity=4" in proc.stderr and "resume=true" in proc.stderr
    assert str(tmp_path / "checkpoint.pt") in proc.stderr and "Traceback" not in proc.stderr
    stopped_at = int(read_metrics(tmp_path)[-1]["frames"])
    proc = daqn_train(*small, f"total_frames={stopped_at + 1000}", "agent.network.head_capacity=32",
                      "resume=true", f"hydra.run.dir={tmp_path}")
    assert "resumed" in proc.stdout
    assert int(read_metrics(tmp_path)[-1]["frames"]) >= stopped_at + 1000
    learner = load(tmp_path / "checkpoint.pt")["agent"]["learner"]
    assert learner["loss_module"]["value_network_params.module.head_weight"].shape[0] == 32
    assert learner["num_heads"][0] >= 3  # the heads from before the stop came along


def test_multirun_runs_each_job_in_its_own_directory(tmp_path):
    sweep = tmp_path / "sweep"
    daqn_train("-m", *SMALL, "total_frames=600", "seed=0,1", f"hydra.sweep.dir={sweep}")
    runs = sorted(p.parent for p in sweep.rglob("metrics.csv"))
    assert len(runs) == 2 and runs[0] != runs[1]


def test_misspelt_key_fails_at_start_up_naming_it(tmp_path):
    proc = daqn_train("agent.planner.n_explor=5", f"hydra.run.dir={tmp_path}", check=False)
    assert proc.returncode != 0
    assert "n_explor" in proc.stderr + proc.stdout


def test_unknown_env_lists_the_choices(tmp_path):
    proc = daqn_train("env=pong", f"hydra.run.dir={tmp_path}", check=False)
    assert proc.returncode != 0
    out = proc.stderr + proc.stdout
    assert "four_rooms" in out and "toy_mr" in out


@pytest.mark.parametrize("env, expected", [
    ("four_rooms", {"m": 20, "n_explore": 50, "optim": "adam", "action_gap": 0.5, "heads": 300}),
    ("toy_mr", {"m": 100, "n_explore": 100, "optim": "adam", "action_gap": 0.5, "heads": 300}),
    ("montezuma", {"m": 100, "n_explore": 100, "optim": "rmsprop", "action_gap": 0.0, "heads": 2000}),
    ("venture", {"m": 100, "n_explore": 100, "optim": "rmsprop", "action_gap": 0.0, "heads": 2000}),
])
def test_presets_follow_the_env_name_not_the_file_name(tmp_path, env, expected):
    from hydra import compose, initialize_config_dir

    from daqn.train import CONF_DIR
    # a user's own env file, named otherwise, for the same env
    (tmp_path / "env").mkdir()
    (tmp_path / "env" / "my_env.yaml").write_text((REPO / "conf" / "env" / f"{env}.yaml").read_text())
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose("config", overrides=[f"env={env}", "agent=daqn"])
        users = compose("config", overrides=[f"hydra.searchpath=[file://{tmp_path}]", "env=my_env", "agent=daqn"])
        paper = compose("config", overrides=[f"env={env}", "agent=daqn_paper"])
        overridden = compose("config", overrides=[f"env={env}", "agent=daqn", "agent.planner.m=7"])
    for a in (cfg.agent, users.agent):
        assert {"m": a.planner.m, "n_explore": a.planner.n_explore, "optim": a.optim.name,
                "action_gap": a.learner.action_gap, "heads": a.network.head_capacity} == expected
    # agent=daqn_paper: the paper's constants, only the head count (a size) per domain
    p = paper.agent
    assert (p.name, p.optim.name, p.optim.lr, p.learner.action_gap, p.planner.m, p.learner.target_update_every,
            p.network.head_capacity) == ("daqn_paper", "rmsprop", 2.5e-4, 0.0, 100, 30_000, expected["heads"])
    assert overridden.agent.planner.m == 7  # the command line replaces a preset's lookup


def test_missing_conf_dir_is_a_clear_error(monkeypatch, tmp_path):
    import daqn.train
    monkeypatch.setattr(daqn.train, "CONF_DIR", str(tmp_path / "conf"))
    monkeypatch.setattr(sys, "argv", ["daqn-train"])
    with pytest.raises(SystemExit) as err:
        daqn.train.main()
    assert "pip install -e ." in str(err.value) and str(tmp_path / "conf") in str(err.value)


def test_wheel_ships_the_maps(tmp_path):
    """A non-editable install must still find the bundled maps (package data)."""
    import shutil
    import zipfile
    root = Path(__file__).resolve().parent.parent
    src = tmp_path / "src"
    shutil.copytree(root / "daqn", src / "daqn", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("setup.cfg", "pyproject.toml", "README.md"):
        shutil.copy(root / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp_path / "dist"), str(src)], check=True, capture_output=True, timeout=240)
    names = zipfile.ZipFile(next((tmp_path / "dist").glob("daqn-*.whl"))).namelist()
    maps = sorted(p.name for p in (root / "daqn" / "envs" / "maps").glob("*.txt"))
    assert maps and all(f"daqn/envs/maps/{m}" in names for m in maps)


def test_evaluation_protocols_are_a_config_group():
    from hydra import compose, initialize_config_dir

    from daqn.train import CONF_DIR, build_envs
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        quick = compose("config")
        original = compose("config", overrides=["eval=original", "eval.max_episode_steps=7"])
        paper = compose("config", overrides=["eval=paper", "eval.every_frames=1000"])
    assert (quick.eval.protocol, quick.eval.every_frames, quick.eval.epsilon) == ("quick", 25_000, 0.01)
    assert (original.eval.protocol, original.eval.every_frames, original.eval.frames, original.eval.epsilon) == (
        "original", 250_000, 12_500, 0.001)
    assert (paper.eval.every_frames, paper.eval.frames, paper.eval.max_episode_steps) == (1000, 500_000, None)
    env, eval_env = build_envs(original)  # evaluation episodes end at the protocol's cap, training ones do not
    lengths = [e.rollout(50, break_when_any_done=True).shape[0] for e in (env, eval_env)]
    assert lengths == [50, 7]
