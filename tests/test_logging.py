"""RunLogger: metrics.csv rows, resume truncation, TorchRL tensorboard / wandb backends, media."""
import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from daqn.logging import DEFAULT_COLUMNS, RunLogger, video_to_thwc, write_run_info

COLUMNS = ("frames", "fps", "eval_reward", "loss")


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_rows_written_in_column_order_with_empty_missing_cells(tmp_path):
    with RunLogger(tmp_path, columns=COLUMNS) as logger:
        logger.log_scalars(1000, {"loss": torch.tensor(0.5), "fps": 123.25})
        logger.log_scalars(2000, {"eval_reward": np.float32(3.0), "fps": 100, "loss": None})
        logger.log_scalars(3000, {"fps": float("nan")})
    rows = read_csv(tmp_path / "metrics.csv")
    assert rows[0] == list(COLUMNS)
    assert rows[1] == ["1000", "123.25", "", "0.5"]
    assert rows[2] == ["2000", "100", "3", ""]
    assert rows[3] == ["3000", "", "", ""]


def test_default_columns_match_the_training_metrics(tmp_path):
    with RunLogger(tmp_path) as logger:
        logger.log_scalars(10, {"rooms_discovered": 2, "option_success_mean": 0.125})
    header, row = read_csv(tmp_path / "metrics.csv")
    assert tuple(header) == DEFAULT_COLUMNS
    assert row[header.index("rooms_discovered")] == "2"
    assert row[header.index("option_success_mean")] == "0.125"


def test_each_row_is_on_disk_before_the_next_call(tmp_path):
    logger = RunLogger(tmp_path, columns=COLUMNS)
    logger.log_scalars(1, {"fps": 1.0})
    # read through a separate handle while the logger is still open
    assert read_csv(tmp_path / "metrics.csv")[1] == ["1", "1", "", ""]
    logger.close()


def test_sigkill_loses_no_written_row(tmp_path):
    script = textwrap.dedent(
        f"""
        import os, signal
        from daqn.logging import RunLogger
        logger = RunLogger({str(tmp_path)!r}, columns=("frames", "fps"))
        for i in range(1, 6):
            logger.log_scalars(i * 100, {{"fps": i}})
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).parents[1])
    assert result.returncode == -9
    rows = read_csv(tmp_path / "metrics.csv")
    assert [r[0] for r in rows[1:]] == ["100", "200", "300", "400", "500"]


def test_bad_input_errors(tmp_path):
    with pytest.raises(ValueError, match="choose from"):
        RunLogger(tmp_path / "a", backends=("csv", "mlflow"))
    with RunLogger(tmp_path / "b", columns=COLUMNS) as logger:
        with pytest.raises(ValueError, match="unknown metric"):
            logger.log_scalars(1, {"reward": 1.0})
        with pytest.raises(ValueError, match="scalar"):
            logger.log_scalars(1, {"loss": torch.zeros(3)})
        logger.log_scalars(5, {"loss": 1.0})
        with pytest.raises(ValueError, match="frames must increase"):
            logger.log_scalars(5, {"loss": 2.0})
    with pytest.raises(FileExistsError, match="resume=True"):
        RunLogger(tmp_path / "b", columns=COLUMNS)


def test_resume_truncates_rows_after_checkpoint_and_keeps_header(tmp_path):
    with RunLogger(tmp_path, columns=COLUMNS) as logger:
        for frames in (1000, 2000, 3000, 4000):
            logger.log_scalars(frames, {"fps": frames / 10})
    header_bytes = (tmp_path / "metrics.csv").read_bytes().split(b"\n")[0]
    # simulate a kill in the middle of writing a row
    with open(tmp_path / "metrics.csv", "ab") as f:
        f.write(b"5000,50")

    with RunLogger(tmp_path, columns=COLUMNS, resume=True) as logger:
        assert logger.last_frames == 4000  # the partial row was dropped
        with pytest.raises(ValueError, match="truncate_after"):
            logger.log_scalars(3000, {"fps": 1.0})
        assert logger.truncate_after(2000) == 2
        logger.log_scalars(3000, {"fps": 999.0})
        logger.log_scalars(4000, {"fps": 998.0})
    data = (tmp_path / "metrics.csv").read_bytes()
    assert data.split(b"\n")[0] == header_bytes
    assert data.count(b"frames") == 1
    rows = read_csv(tmp_path / "metrics.csv")
    assert [(r[0], r[1]) for r in rows[1:]] == [("1000", "100"), ("2000", "200"), ("3000", "999"), ("4000", "998")]


def test_resume_rejects_different_columns_and_truncate_to_zero(tmp_path):
    with RunLogger(tmp_path, columns=COLUMNS) as logger:
        logger.log_scalars(10, {"fps": 1})
    with pytest.raises(ValueError, match="header"):
        RunLogger(tmp_path, columns=("frames", "fps"), resume=True)
    with RunLogger(tmp_path, columns=COLUMNS, resume=True) as logger:
        assert logger.truncate_after(0) == 1
        assert logger.last_frames is None
        logger.log_scalars(5, {"fps": 2})
    assert [r[0] for r in read_csv(tmp_path / "metrics.csv")] == ["frames", "5"]


def test_resume_with_more_columns_widens_the_file(tmp_path):
    """A run resumed by a daqn that logs more columns keeps its rows; the new cells start empty."""
    with RunLogger(tmp_path, columns=("frames", "fps")) as logger:
        logger.log_scalars(10, {"fps": 1})
        logger.log_scalars(20, {"fps": 2})
    with RunLogger(tmp_path, columns=("frames", "fps", "stranded_runs"), resume=True) as logger:
        assert logger.last_frames == 20 and logger.truncate_after(10) == 1
        logger.log_scalars(20, {"fps": 3, "stranded_runs": 7})
    assert read_csv(tmp_path / "metrics.csv") == [["frames", "fps", "stranded_runs"], ["10", "1", ""], ["20", "3", "7"]]


def test_video_and_image_saved_for_csv(tmp_path):
    from PIL import Image

    png = tmp_path / "graph.png"
    Image.fromarray(np.full((8, 12, 3), 200, np.uint8)).save(png)
    video_tchw = torch.randint(0, 255, (4, 3, 10, 14), dtype=torch.uint8)
    with RunLogger(tmp_path / "run") as logger:
        logger.log_image("abstract_graph", png, frames=500)
        gif_path = logger.log_video("eval", video_tchw, step=500, fps=10)
    assert (tmp_path / "run" / "images" / "abstract_graph_500.png").read_bytes() == png.read_bytes()
    gif = Image.open(gif_path)
    assert gif.format == "GIF" and gif.n_frames == 4 and gif.size == (14, 10)


def test_video_layouts():
    thwc = np.zeros((2, 5, 7, 3), np.uint8)
    assert video_to_thwc(thwc).shape == (2, 5, 7, 3)
    assert video_to_thwc(thwc.transpose(0, 3, 1, 2)).shape == (2, 5, 7, 3)
    assert video_to_thwc(np.zeros((2, 1, 5, 7), np.uint8)).shape == (2, 5, 7, 3)
    with pytest.raises(ValueError, match="T,H,W,3"):
        video_to_thwc(np.zeros((2, 5, 7), np.uint8))


def test_tensorboard_events_scalars_media_and_purge_on_resume(tmp_path):
    from PIL import Image
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    png = tmp_path / "g.png"
    Image.fromarray(np.zeros((6, 6, 3), np.uint8)).save(png)
    with RunLogger(tmp_path, backends=("csv", "tensorboard"), exp_name="exp", columns=COLUMNS,
                   config={"seed": 3}) as logger:
        for frames in (100, 200, 300):
            logger.log_scalars(frames, {"fps": frames, "eval_reward": None})
        logger.log_image("graph", png, 300)
        logger.log_video("eval", np.zeros((3, 6, 6, 3), np.uint8), step=300)
    with RunLogger(tmp_path, backends=("tensorboard",), exp_name="exp", columns=COLUMNS, resume=True) as logger:
        logger.truncate_after(100)
        logger.log_scalars(200, {"fps": -1.0})
    tb_dir = tmp_path / "tensorboard" / "exp"
    assert list(tb_dir.glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0, "images": 0}).Reload()
    fps = [(e.step, e.value) for e in acc.Scalars("fps")]
    assert fps == [(100, 100.0), (200, -1.0)]  # the old 200/300 events are purged
    assert "eval_reward" not in acc.Tags()["scalars"]
    assert set(acc.Tags()["images"]) >= {"graph", "eval"}


@pytest.mark.timeout(60)
def test_wandb_offline_run_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.delenv("WANDB_DIR", raising=False)
    monkeypatch.setenv("WANDB_API_KEY", "")  # no credentials: it must not try to log in
    with RunLogger(tmp_path, backends=("csv", "wandb"), exp_name="w", group="daqn", columns=COLUMNS,
                   config={"seed": 1}) as logger:
        assert os.environ["WANDB_MODE"] == "offline"
        assert os.environ["WANDB_DIR"] == str(tmp_path)
        logger.log_scalars(100, {"fps": 10.0, "loss": 0.5})
        logger.log_video("eval", np.zeros((2, 4, 4, 3), np.uint8), step=100)
    run_dirs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(run_dirs) == 1
    run_id = (tmp_path / "wandb_run_id.txt").read_text().strip()
    assert (run_dirs[0] / f"run-{run_id}.wandb").stat().st_size > 0
    assert "wandb sync" in capsys.readouterr().out
    assert read_csv(tmp_path / "metrics.csv")[1] == ["100", "10", "", "0.5"]


def test_write_run_info(tmp_path):
    import json

    path = write_run_info(tmp_path, agent="daqn", seed=2, env="toy_mr")
    assert json.loads(path.read_text()) == {"agent": "daqn", "seed": 2, "env": "toy_mr"}
