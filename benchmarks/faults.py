"""Fault injection through the real ``daqn-train`` command line: what a careless or hostile user does.

Each case starts from a copy of one short finished run (or a fresh directory), does the wrong
thing and classifies what happened:

* ``refused``: exit status 2, one line on stderr starting ``daqn-train: error:``, no traceback,
  and the run directory byte-identical to before;
* ``survived``: the run went on (or resumed) and its metrics rows are whole;
* anything else is ``failed``, with the output's tail.

``rows_lost`` counts metrics rows at frames up to the newest checkpoint that are gone after the
case (rows written after it are re-logged by the resumed run, as the loop is deterministic); it
must be 0 in every case. The checkpoint-size figures are the bytes of a 3k-frame run's
checkpoint at the default replay capacity (1M transitions).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.faults`` (about 3-4 minutes on 2 cores;
JSON on the last line of stdout).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_SILENT": "true"}
QUICK = ["eval.every_frames=300", "eval.frames=100", "logger.every_frames=200", "agent.replay.capacity=2000",
         "agent.learner.learning_starts=200", "checkpoint.every_frames=300", "progress=false"]
SECTORS = REPO / "daqn" / "envs" / "maps" / "toy_mr_abs.txt"


def daqn_train(run_dir: Path, *overrides: str, timeout: int = 300, **popen) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "daqn.train", *QUICK, *overrides, f"hydra.run.dir={run_dir}"]
    return subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=timeout, **popen)


def snapshot(folder: Path) -> dict:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def metric_rows(run_dir: Path) -> list[str]:
    path = run_dir / "metrics.csv"
    return path.read_text(errors="replace").splitlines()[1:] if path.exists() else []


def checkpoint_frames(run_dir: Path) -> int:
    import torch

    path = run_dir / "checkpoint.pt"
    return torch.load(path, weights_only=False)["frames"] if path.exists() else 0


def rows_lost(before: list[str], after: list[str], upto: int) -> int:
    """Rows of ``before`` at frames <= ``upto`` that ``after`` no longer holds byte for byte."""
    kept = set(after)
    return sum(1 for row in before if int(float(row.split(",")[0])) <= upto and row not in kept)


def refusal(proc: subprocess.CompletedProcess, before: dict, run_dir: Path, expect: str) -> dict:
    err = proc.stderr.strip()
    clear = (proc.returncode == 2 and err.startswith("daqn-train: error:") and len(err.splitlines()) == 1
             and "Traceback" not in err and expect in err)
    unchanged = snapshot(run_dir) == before
    return {"outcome": "refused" if clear and unchanged else "failed", "dir_unchanged": unchanged,
            "message": err.splitlines()[-1] if err else proc.stdout[-300:]}


class Cases:
    """One method a case; each returns its record (outcome, message, rows_lost)."""

    def __init__(self, work: Path):
        self.work = work
        self.base = work / "base"
        proc = daqn_train(self.base, "total_frames=900")
        if proc.returncode != 0:
            raise RuntimeError(f"the base run failed:\n{proc.stderr[-2000:]}")

    def copy(self, name: str) -> Path:
        target = self.work / name
        shutil.copytree(self.base, target)
        return target

    def refused_case(self, name: str, overrides: list[str], expect: str, prepare=None) -> dict:
        run_dir = self.copy(name)
        if prepare:
            prepare(run_dir)
        before, rows = snapshot(run_dir), metric_rows(run_dir)
        record = refusal(daqn_train(run_dir, *overrides), before, run_dir, expect)
        record["rows_lost"] = rows_lost(rows, metric_rows(run_dir), 10**12)
        return record

    # ----------------------------------------------------------------- refused
    def existing_dir_without_resume(self):
        return self.refused_case("existing", ["total_frames=900"], "already holds a run")

    def resume_with_another_agent(self):
        return self.refused_case("agent", ["total_frames=900", "resume=true", "agent=ddqn"], "agent._target_")

    def resume_with_another_env(self):
        return self.refused_case("env", ["total_frames=900", "resume=true", "env=toy_mr"], "env.name")

    def resume_with_another_seed(self):
        return self.refused_case("seed", ["total_frames=900", "resume=true", "seed=7"], "seed: 0 -> 7")

    def resume_with_other_hyperparameters(self):
        return self.refused_case("hparams", ["total_frames=900", "resume=true", "agent.planner.m=3",
                                             "agent.learner.batch_size=8"], "agent.planner.m: 20 -> 3")

    def resume_metrics_without_checkpoint(self):
        def drop(run_dir):
            for name in ("checkpoint.pt", "checkpoint.prev.pt"):
                (run_dir / name).unlink()
        return self.refused_case("no_ckpt", ["total_frames=900", "resume=true"], "no checkpoint", drop)

    def damaged_checkpoint(self):
        def flip(run_dir):
            path = run_dir / "checkpoint.pt"
            data = bytearray(path.read_bytes())
            data[len(data) // 2] ^= 0x01
            path.write_bytes(bytes(data))
        return self.refused_case("damaged", ["total_frames=1200", "resume=true"], "checkpoint.prev.pt", flip)

    def bad_numbers(self):
        records = [self.refused_case(f"numbers{i}", [*over, "resume=true"], over[0].split("=")[0])
                   for i, over in enumerate([["total_frames=0"], ["total_frames=-100"], ["collector.num_envs=0"]])]
        return {"outcome": "refused" if all(r["outcome"] == "refused" for r in records) else "failed",
                "message": " | ".join(r["message"] for r in records),
                "rows_lost": sum(r["rows_lost"] for r in records)}

    def fresh_refusal(self, name: str, overrides: list[str], expect: str) -> dict:
        run_dir = self.work / name
        run_dir.mkdir()
        record = refusal(daqn_train(run_dir, *overrides), {}, run_dir, expect)
        return {**record, "rows_lost": 0}

    def unlabelled_sector_cell(self):
        lines = SECTORS.read_text().splitlines()
        lines[2] = "||" + lines[2][2:]  # the first room's floor cell (1, 1) loses its label
        sectors = self.work / "unlabelled_abs.txt"
        sectors.write_text("\n".join(lines) + "\n")
        return self.fresh_refusal("unlabelled", ["env=toy_mr", f"env.sector_file={sectors}", "total_frames=900"],
                                  "no sector label")

    def binary_map_file(self):
        binary = self.work / "binary_map.txt"
        binary.write_bytes(bytes(range(256)))
        return self.fresh_refusal("binary", [f"env.map_file={binary}", "total_frames=900"], "looks binary")

    def resume_without_a_run(self):
        """``resume=true`` with a forgotten ``hydra.run.dir``: a fresh directory, nothing to resume."""
        return self.fresh_refusal("forgotten_dir", ["total_frames=900", "resume=true"], "holds no run")

    def directory_as_map_file(self):
        return self.fresh_refusal("dir_map", [f"env.map_file={self.work}", "total_frames=900"], "is a directory")

    def read_only_run_dir(self):
        """A directory that may not be written: immutable (``chattr +i``) when we are root, who
        may write anywhere else, read-only by mode otherwise."""
        run_dir = self.copy("read_only")
        as_root = os.geteuid() == 0
        lock = ["chattr", "+i", str(run_dir)] if as_root else ["chmod", "555", str(run_dir)]
        unlock = ["chattr", "-i", str(run_dir)] if as_root else ["chmod", "755", str(run_dir)]
        if subprocess.run(lock, capture_output=True).returncode != 0:
            return {"outcome": "skipped", "message": f"{' '.join(lock)} is not possible here", "rows_lost": 0}
        try:
            before = snapshot(run_dir)
            record = refusal(daqn_train(run_dir, "total_frames=1200", "resume=true"), before, run_dir,
                             "not writable")
        finally:
            subprocess.run(unlock, capture_output=True)
        return {**record, "rows_lost": 0}

    # ----------------------------------------------------------------- survived
    def two_resumes_at_once(self):
        run_dir = self.copy("concurrent")
        rows, saved = metric_rows(run_dir), checkpoint_frames(run_dir)
        first = subprocess.Popen([sys.executable, "-m", "daqn.train", *QUICK, "total_frames=3000", "resume=true",
                                  f"hydra.run.dir={run_dir}"], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 120
        while time.time() < deadline and f'"pid": {first.pid},' not in (run_dir / ".daqn.lock").read_text():
            time.sleep(0.1)
        second = daqn_train(run_dir, "total_frames=3000", "resume=true")
        first.communicate(timeout=300)
        after = metric_rows(run_dir)
        frames = [int(float(r.split(",")[0])) for r in after]
        whole = first.returncode == 0 and frames == sorted(set(frames)) and "\0" not in "".join(after)
        clear = second.returncode == 2 and "in use by pid" in second.stderr
        return {"outcome": "survived" if whole and clear else "failed",
                "message": second.stderr.strip().splitlines()[-1] if second.stderr.strip() else "",
                "rows_lost": rows_lost(rows, after, saved)}

    def sigkill_then_resume(self):
        run_dir = self.work / "killed"
        proc = subprocess.Popen([sys.executable, "-m", "daqn.train", *QUICK, "total_frames=3000",
                                 f"hydra.run.dir={run_dir}"], cwd=REPO, env=ENV, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.time() + 200
        while time.time() < deadline and proc.poll() is None and checkpoint_frames_safe(run_dir) < 600:
            time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        rows, saved = metric_rows(run_dir), checkpoint_frames(run_dir)
        resumed = daqn_train(run_dir, "total_frames=3000", "resume=true")
        after = metric_rows(run_dir)
        ok = resumed.returncode == 0 and f"resumed {run_dir} at frame {saved}" in resumed.stdout
        return {"outcome": "survived" if ok else "failed", "message": f"killed with a checkpoint at {saved}",
                "rows_lost": rows_lost(rows, after, saved)}


def checkpoint_frames_safe(run_dir: Path) -> int:
    try:
        return checkpoint_frames(run_dir)
    except Exception:  # noqa: BLE001 - not written yet, or being replaced
        return 0


def checkpoint_sizes(work: Path) -> dict:
    """Bytes of a 3k-frame run's checkpoint with the default 1M-transition replay."""
    sizes = {}
    for env in ("four_rooms", "toy_mr"):
        run_dir = work / f"size_{env}"
        proc = subprocess.run([sys.executable, "-m", "daqn.train", f"env={env}", "total_frames=3000",
                               "eval.every_frames=100000", "eval.frames=100", "progress=false",
                               f"hydra.run.dir={run_dir}"], cwd=REPO, env=ENV, capture_output=True, text=True,
                              timeout=600)
        sizes[env] = (run_dir / "checkpoint.pt").stat().st_size if proc.returncode == 0 else proc.stderr[-300:]
    return sizes


def main() -> dict:
    with tempfile.TemporaryDirectory(prefix="daqn_faults_") as tmp:
        cases = Cases(Path(tmp))
        names = [n for n in vars(Cases) if not n.startswith("_") and n not in
                 ("copy", "refused_case", "fresh_refusal")]
        results = {}
        for name in names:
            try:
                results[name] = getattr(cases, name)()
            except Exception as err:  # noqa: BLE001 - a broken case is a result too
                results[name] = {"outcome": "failed", "message": f"{type(err).__name__}: {err}", "rows_lost": None}
            print(f"{name}: {results[name]['outcome']}", file=sys.stderr, flush=True)
        sizes = checkpoint_sizes(Path(tmp))
    outcomes = [r["outcome"] for r in results.values()]
    summary = {"cases_tried": len(results), "refused_clearly": outcomes.count("refused"),
               "survived": outcomes.count("survived"), "failed": outcomes.count("failed"),
               "skipped": outcomes.count("skipped"),
               "metrics_rows_lost": sum(r["rows_lost"] or 0 for r in results.values()),
               "checkpoint_bytes_3k_frames": sizes, "cases": results}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
