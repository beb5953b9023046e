"""Scale-out and robustness through the real CLI: launchers, SIGKILL + resume, determinism, NaN."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import ENV, REPO, daqn_train, read_metrics, train_cmd  # noqa: E402

QUICK = ["eval.every_frames=1000", "eval.frames=200", "logger.every_frames=500",
         "agent.replay.capacity=5000", "progress=false"]


@pytest.mark.parametrize("launcher", ["local_parallel", "local_submitit"])
def test_local_launchers_run_each_job_in_its_own_directory(tmp_path, launcher):
    daqn_train("-m", f"hydra/launcher={launcher}", *QUICK, "total_frames=500", "seed=0,1",
        f"hydra.sweep.dir={tmp_path}")
    runs = sorted(p.parent.name for p in tmp_path.rglob("metrics.csv"))
    assert runs == ["0-four_rooms-daqn-seed0", "1-four_rooms-daqn-seed1"]


def test_sigkill_then_resume_continues_from_the_last_checkpoint_with_its_replay(tmp_path):
    run_dir = tmp_path / "killed"
    # the replay is over replay_max_bytes: the periodic checkpoints take it by the time-share rule
    overrides = [*QUICK, "total_frames=4000", "checkpoint.every_frames=1000", "checkpoint.replay_max_bytes=0",
                 "checkpoint.replay_time_share=0.9", "agent.learner.learning_starts=500", f"hydra.run.dir={run_dir}"]
    proc = subprocess.Popen(train_cmd(*overrides), cwd=REPO, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = run_dir / "checkpoint.pt"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists() and len(read_metrics(run_dir)) >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    saved = torch.load(ckpt, weights_only=False)["frames"]  # a whole file, never a torn one
    assert 1000 <= saved < 4000
    out = daqn_train(*overrides, "resume=true")
    assert f"resumed {run_dir} at frame {saved} with its replay" in out.stdout
    frames = [int(r["frames"]) for r in read_metrics(run_dir)]
    assert frames == sorted(set(frames)), frames  # exactly one row per logged frame count
    assert frames[-1] >= 4000
    assert not list(run_dir.glob(".checkpoint.pt.tmp-*"))
    gaps = [b - a for a, b in zip(frames, frames[1:])]
    assert max(gaps) <= 1000 + 32, frames  # nothing lost beyond the interval since the checkpoint


def _start_and_wait_for_rows(overrides, run_dir, rows, **popen):
    """Start ``daqn-train`` in the background and return once it has logged ``rows`` metric rows."""
    proc = subprocess.Popen(train_cmd(*overrides), cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **popen)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if (run_dir / "metrics.csv").exists() and len(read_metrics(run_dir)) >= rows:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run finished before it could be stopped"
    return proc


def test_sigterm_writes_a_last_checkpoint_and_resume_continues(tmp_path):
    run_dir = tmp_path / "stopped"
    # no periodic checkpoint before the signal: everything kept comes from the stop itself; the
    # replay is too big for a periodic checkpoint but goes into the last one
    overrides = [*QUICK, "total_frames=6000", "checkpoint.every_frames=100000",
                 "checkpoint.replay_max_bytes=0", "agent.learner.learning_starts=500", f"hydra.run.dir={run_dir}"]
    proc = _start_and_wait_for_rows(overrides, run_dir, rows=3)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, out[-2000:]
    last = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    saved = last["frames"]
    assert 1500 <= saved < 6000
    assert "replay" in last["agent"] and len(last["agent"]["replay"]["last_serial"]) == 1
    assert f"SIGTERM: stopped at frame {saved}" in out and "resume=true" in out
    resumed = daqn_train(*overrides, "resume=true")
    assert f"resumed {run_dir} at frame {saved} with its replay" in resumed.stdout
    frames = [int(r["frames"]) for r in read_metrics(run_dir)]
    assert frames == sorted(set(frames)) and frames[-1] >= 6000


def test_same_seed_gives_identical_metrics_for_6k_frames(tmp_path):
    # 6k frames: past learning_starts (2,000) with 4,000 frames of updates and two evaluations; 10k
    # hit the suite's 300 s timeout on 2 cores shared with two training runs
    procs = [subprocess.Popen(train_cmd(*QUICK, "total_frames=6000", "device=cpu",
                                        "eval.every_frames=3000", "seed=3", f"hydra.run.dir={tmp_path / str(i)}"),
                              cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=400)
        assert p.returncode == 0, err[-3000:]
    a, b = (read_metrics(tmp_path / str(i)) for i in range(2))
    for row in a + b:
        row.pop("fps")
    assert a == b and int(a[-1]["frames"]) >= 6000
    assert any(r["loss"] for r in a)  # learning happened, so the comparison covers the updates


def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    proc = daqn_train(*QUICK, "total_frames=20000", "checkpoint.every_frames=500", "agent.learner.learning_starts=600",
               "agent.optim.lr=1e30", f"hydra.run.dir={tmp_path}", check=False)
    assert proc.returncode != 0
    assert "training stopped at frame" in proc.stderr + proc.stdout
    assert "last good checkpoint" in proc.stderr + proc.stdout
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    for name, tensor in state["agent"]["learner"]["loss_module"].items():
        if torch.is_tensor(tensor) and tensor.is_floating_point():
            assert torch.isfinite(tensor).all(), name


def test_two_parallel_envs_keep_one_running_option_each(tmp_path):
    daqn_train(*QUICK, "total_frames=1000", "collector.num_envs=2", "collector.parallel=true",
               "agent.learner.learning_starts=300", f"hydra.run.dir={tmp_path}")
    rows = read_metrics(tmp_path)
    assert int(rows[-1]["frames"]) >= 1000 and any(r["loss"] for r in rows)


def test_stop_request_keeps_ignored_signals_ignored_and_restores_handlers():
    from daqn.checkpoint import StopRequest

    before_term = signal.getsignal(signal.SIGTERM)
    before_int = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as under nohup / a background job
    try:
        with StopRequest() as stop:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) == stop._handle
            signal.raise_signal(signal.SIGTERM)
            assert stop.received == "SIGTERM" and stop.exit_code == 128 + signal.SIGTERM
            with pytest.raises(KeyboardInterrupt, match="second SIGTERM"):
                signal.raise_signal(signal.SIGTERM)
        assert signal.getsignal(signal.SIGTERM) == before_term
    finally:
        signal.signal(signal.SIGINT, before_int)


def test_ctrl_c_to_the_process_group_stops_a_parallel_env_run_with_a_checkpoint(tmp_path):
    """Ctrl-C in a terminal reaches the workers too; the run must still end cleanly and save."""
    import os
    run_dir = tmp_path / "interrupted"
    overrides = [*QUICK, "total_frames=20000", "checkpoint.every_frames=100000", "collector.num_envs=2",
                 "collector.parallel=true", "agent.learner.learning_starts=300", f"hydra.run.dir={run_dir}"]
    # its own process group, Ctrl-C heard (a background shell would hand it down ignored)
    proc = _start_and_wait_for_rows(overrides, run_dir, rows=2, start_new_session=True,
                                    preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal does: the main process and its workers
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGINT, out[-2000:]
    saved = torch.load(run_dir / "checkpoint.pt", weights_only=False)["frames"]
    assert 1000 <= saved < 20000 and f"SIGINT: stopped at frame {saved}" in out
