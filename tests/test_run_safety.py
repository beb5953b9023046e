"""Nothing lost, nothing mixed: run-directory lock, checks before writes, checkpoint integrity.

Most cases open a real run directory in-process (``daqn.run_dir.open_run``, as ``daqn-train``
does after Hydra); two go through the real command line for its one-line errors.
"""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import ENV, REPO, read_metrics, train_cmd  # noqa: E402

from benchmarks.faults import snapshot  # noqa: E402 - every file's digest: what 'byte-identical' compares
from daqn.checkpoint import (CheckpointCorruptError, Checkpointer, ReplayInCheckpoints, load,  # noqa: E402
                             save_atomic, verify)
from daqn.config import ConfigError, validate  # noqa: E402
from daqn.errors import UsageError  # noqa: E402
from daqn.run_dir import RunDirError, open_run  # noqa: E402
from daqn.train import CONF_DIR, run  # noqa: E402

QUICK = ["eval.every_frames=300", "eval.frames=100", "logger.every_frames=200", "agent.replay.capacity=2000",
         "agent.learner.learning_starts=200", "checkpoint.every_frames=300", "progress=false"]


def config(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        return compose("config", overrides=[*QUICK, *overrides])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished 900-frame Four Rooms run (two checkpoints: the newest and the previous)."""
    run_dir = tmp_path_factory.mktemp("runs") / "base"
    run(config("total_frames=900"), run_dir)
    return run_dir


@pytest.fixture
def run_copy(trained, tmp_path):
    target = tmp_path / "run"
    shutil.copytree(trained, target)
    return target


def test_a_finished_run_keeps_two_verified_checkpoints(trained):
    assert verify(trained / "checkpoint.pt") is True and verify(trained / "checkpoint.prev.pt") is True
    assert load(trained / "checkpoint.prev.pt")["frames"] < load(trained / "checkpoint.pt")["frames"]
    assert (trained / ".hydra" / "config.yaml").is_file()


def test_a_second_process_is_refused_while_the_run_dir_is_held(run_copy):
    first = open_run(config("total_frames=2000", "resume=true"), run_copy)
    try:
        first.commit(config("total_frames=2000", "resume=true"))
        before = snapshot(run_copy)
        with pytest.raises(RunDirError, match=r"in use by pid \d+ on .* wait for it"):
            open_run(config("total_frames=2000", "resume=true"), run_copy)
        assert snapshot(run_copy) == before
    finally:
        first.close()
    open_run(config("total_frames=2000", "resume=true"), run_copy).close()  # released with the holder


@pytest.mark.parametrize("overrides, message", [
    (["total_frames=900"], r"already holds a run \(\d+ metrics rows\); pass resume=true"),
    (["total_frames=900", "resume=true", "seed=5"], r"seed: 0 -> 5"),
    (["total_frames=900", "resume=true", "agent.planner.m=3", "agent.learner.batch_size=8"],
     r"agent.learner.batch_size: 32 -> 8; agent.planner.m: 20 -> 3"),
    (["total_frames=900", "resume=true", "agent=ddqn"], r"agent._target_: .*DAQNAgent' -> .*DDQNAgent'"),
    (["total_frames=0", "resume=true"], r"total_frames=0 \(must be an integer >= 1\)"),
])
def test_refused_launches_leave_the_run_dir_byte_identical(run_copy, overrides, message):
    before = snapshot(run_copy)
    with pytest.raises((RunDirError, ConfigError), match=message):
        open_run(config(*overrides), run_copy)
    assert snapshot(run_copy) == before


def test_resume_may_change_only_the_allowed_keys(run_copy):
    opened = open_run(config("total_frames=1500", "resume=true", "eval.frames=50", "logger.every_frames=100",
                             "progress=true", "checkpoint.every_frames=500"), run_copy)
    opened.close()
    assert opened.state["frames"] >= 900


def test_resume_without_a_checkpoint_never_drops_metrics_rows(run_copy):
    (run_copy / "checkpoint.pt").unlink()
    (run_copy / "checkpoint.prev.pt").unlink()
    rows = read_metrics(run_copy)
    before = snapshot(run_copy)
    with pytest.raises(RunDirError, match=rf"{len(rows)} rows in metrics.csv and no checkpoint"):
        open_run(config("total_frames=900", "resume=true"), run_copy)
    assert snapshot(run_copy) == before


def test_resume_in_a_directory_without_a_run_is_refused(tmp_path):
    with pytest.raises(RunDirError, match="holds no run; point hydra.run.dir at the run to resume"):
        open_run(config("total_frames=900", "resume=true"), tmp_path / "typo")
    assert list((tmp_path / "typo").iterdir()) == []
    (tmp_path / "killed" / ".hydra").mkdir(parents=True)  # started, killed before any row: starts over
    opened = open_run(config("total_frames=900", "resume=true"), tmp_path / "killed")
    opened.close()
    assert opened.state is None


def test_a_damaged_checkpoint_is_refused_naming_the_intact_previous_one(run_copy):
    path = run_copy / "checkpoint.pt"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit, inside the replay's tensors
    path.write_bytes(bytes(data))
    previous = load(run_copy / "checkpoint.prev.pt")["frames"]
    with pytest.raises(CheckpointCorruptError, match=rf"{path} is damaged.*checkpoint.prev.pt \(frame {previous}\) "
                                                     r"is intact: move it over checkpoint.pt"):
        open_run(config("total_frames=900", "resume=true"), run_copy)
    assert Checkpointer(run_copy).last_good() == run_copy / "checkpoint.prev.pt"


def test_checksums_tell_damaged_from_old_unchecked_files(tmp_path):
    save_atomic({"x": torch.arange(1000)}, tmp_path / "new.pt")
    torch.save({"x": torch.arange(1000)}, tmp_path / "old.pt")  # daqn before checksums
    assert verify(tmp_path / "new.pt") is True and verify(tmp_path / "old.pt") is None
    assert torch.equal(torch.load(tmp_path / "new.pt")["x"], torch.arange(1000))  # still a torch file
    (tmp_path / "cut.pt").write_bytes((tmp_path / "new.pt").read_bytes()[:-100])
    assert verify(tmp_path / "cut.pt") is False
    with pytest.raises(CheckpointCorruptError, match="cut.pt is damaged"):
        load(tmp_path / "cut.pt")


def test_a_big_replay_goes_into_periodic_checkpoints_at_a_bounded_share_of_the_time():
    keep = ReplayInCheckpoints(share=0.05)
    assert keep.due(now=0.0)  # no write measured yet: the first one measures it
    keep.saved(now=10.0, seconds=2.0, held_replay=True)
    assert not keep.due(now=49.0)  # 2 s of writing in 39 s would be over 5 %
    keep.saved(now=49.5, seconds=0.1, held_replay=False)  # a checkpoint without it changes nothing
    assert keep.due(now=50.0)
    keep.saved(now=60.0, seconds=4.0, held_replay=True)  # the replay grew: its last write rules
    assert not keep.due(now=100.0) and keep.due(now=140.0)
    never = ReplayInCheckpoints(share=0)
    assert not never.due(now=0.0)
    with pytest.raises(UsageError, match="replay_time_share"):
        ReplayInCheckpoints(share=1.0)


@pytest.mark.parametrize("override", [
    "total_frames=-100", "collector.num_envs=0", "eval.epsilon=1.5", "agent.learner.batch_size=0",
    "agent.planner.min_epsilon=-0.1", "agent.success_fraction=2", "env.step_cap=0", "checkpoint.every_frames=0",
    "checkpoint.replay_time_share=1",
])
def test_every_numeric_key_with_a_domain_is_checked_at_start(override):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"{key}=\S+ \(must be"):
        validate(config(override))


def test_an_error_in_the_loop_saves_a_last_checkpoint_and_resumes(tmp_path, monkeypatch):
    from daqn.agents.daqn_agent import DAQNAgent

    calls = {"n": 0}
    observe = DAQNAgent.observe

    def failing_observe(self, batch):  # a bug that strikes after 20 batches
        calls["n"] += 1
        if calls["n"] == 20:
            raise RuntimeError("injected fault")
        return observe(self, batch)

    monkeypatch.setattr(DAQNAgent, "observe", failing_observe)
    with pytest.raises(SystemExit) as stop:
        run(config("total_frames=5000", "checkpoint.every_frames=100000"), tmp_path)
    message = str(stop.value)
    assert "\n" not in message and "by RuntimeError: injected fault" in message
    assert f"a last checkpoint is at {tmp_path / 'checkpoint.pt'}" in message
    assert "injected fault" in (tmp_path / "train.log").read_text()  # the traceback, for a bug report
    assert load(tmp_path / "checkpoint.pt")["frames"] == 20 * 32
    monkeypatch.setattr(DAQNAgent, "observe", observe)
    summary = run(config("total_frames=900", "checkpoint.every_frames=100000", "resume=true"), tmp_path)
    frames = [int(r["frames"]) for r in read_metrics(tmp_path)]
    assert summary["frames"] >= 900 and frames == sorted(set(frames))


@pytest.mark.parametrize("agent", ["daqn", "ddqn"])
def test_resuming_a_finished_run_trains_no_further(tmp_path, agent):
    # the baselines once mapped "no frames left" to "no end": a finished 1M run resumed ran on
    first = run(config("total_frames=600", f"agent={agent}"), tmp_path)
    rows = read_metrics(tmp_path)
    again = run(config("total_frames=600", f"agent={agent}", "resume=true"), tmp_path)
    assert again["frames"] == first["frames"] and read_metrics(tmp_path) == rows
    assert load(tmp_path / "checkpoint.pt")["frames"] == first["frames"]


def test_a_resume_may_change_how_the_run_is_evaluated_but_not_how_it_trains():
    from omegaconf import OmegaConf

    from daqn.config import resume_differences

    saved = OmegaConf.to_container(config("seed=0"), resolve=True)
    del saved["agent"]["planner"]["eval_options"]  # a checkpoint from before the key
    assert resume_differences(saved, config("seed=0", "agent.planner.eval_options=tried", "eval=original")) == []
    assert resume_differences(saved, config("seed=0", "agent.planner.m=7")) == ["agent.planner.m: 20 -> 7"]


def test_user_errors_end_with_one_line_and_no_traceback(run_copy):
    before = snapshot(run_copy)
    proc = subprocess.run(train_cmd(*QUICK, "total_frames=900", "seed=7", "resume=true", f"hydra.run.dir={run_copy}"),
                          cwd=REPO, env=ENV, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()] and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("daqn-train: error: resume=true would change the run") and "seed: 0 -> 7" in proc.stderr
    assert snapshot(run_copy) == before  # Hydra's .hydra/ and train.log untouched too


@pytest.mark.parametrize("override", ["agent.replay.storage=bogus", "agent.planner.explore_scope=bogus",
                                      "env.obs_mode=bogus", "agent.optim.name=bogus"])
def test_an_unknown_choice_is_a_user_error_behind_hydra_instantiate(override):
    from hydra.utils import instantiate

    from daqn.errors import ConfigError
    from daqn.train import build_envs, user_error

    cfg = config(override)
    with pytest.raises(Exception) as raised:
        env, _ = build_envs(cfg)
        instantiate(cfg.agent, env=env, device="cpu", seed=0, _recursive_=False)
    assert isinstance(user_error(raised.value), ConfigError) and "bogus" in str(user_error(raised.value))


def test_the_fault_benchmark_counts_lost_rows_and_clear_refusals(tmp_path):
    from benchmarks.faults import refusal, rows_lost

    before = ["100,1", "200,2", "300,3"]
    assert rows_lost(before, ["100,1", "200,2", "300,9"], upto=200) == 0  # row 300 came after the checkpoint
    assert rows_lost(before, ["100,1"], upto=200) == 1
    one_line = subprocess.CompletedProcess([], 2, "", "daqn-train: error: run directory X is in use\n")
    assert refusal(one_line, snapshot(tmp_path), tmp_path, "in use")["outcome"] == "refused"
    (tmp_path / "metrics.csv").write_text("frames\n")  # the directory changed
    assert refusal(one_line, {}, tmp_path, "in use")["outcome"] == "failed"
    traceback = subprocess.CompletedProcess([], 1, "", "Traceback (most recent call last):\nValueError: x\n")
    assert refusal(traceback, snapshot(tmp_path), tmp_path, "x")["outcome"] == "failed"
