"""Run logging: one crash-safe ``metrics.csv`` per run plus optional TorchRL loggers.

``metrics.csv`` is the source of truth that ``daqn-plot`` reads. It is written here directly
(not through TorchRL's ``CSVLogger``, which keeps one file per scalar and appends duplicates
on resume) with a fixed column order, one row per logging interval, and ``flush`` + ``fsync``
after every row, so a SIGKILL loses at most the row being written. Rows are keyed by ``frames``
and must be strictly increasing; on resume, :meth:`RunLogger.truncate_after` cuts the rows
written after the checkpoint so the resumed run neither duplicates nor loses rows.

Scalars, images and videos are also forwarded to the TorchRL loggers asked for
(``"tensorboard"``: ``TensorboardLogger``; ``"wandb"``: ``WandbLogger``, offline by default).
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
import shutil
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daqn.errors import ConfigError

BACKENDS = ("csv", "tensorboard", "wandb")
DEFAULT_COLUMNS = (
    "frames",
    "fps",
    "train_reward",
    "eval_reward",
    "rooms_discovered",
    "l1_states",
    "l1_options",
    "option_success_mean",
    "epsilon_mean",
    "loss",
)
METRICS_FILE = "metrics.csv"
RUN_INFO_FILE = "run_info.json"
WANDB_ID_FILE = "wandb_run_id.txt"


def write_run_info(run_dir: str | os.PathLike, agent: str, seed: int, env: str) -> Path:
    """Write ``run_dir/run_info.json`` so ``daqn-plot`` can group runs without Hydra files.

    Example:
        >>> write_run_info("runs/daqn_s0", agent="daqn", seed=0, env="toy_mr")  # doctest: +SKIP
    """
    path = Path(run_dir) / RUN_INFO_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"agent": str(agent), "seed": int(seed), "env": str(env)}) + "\n")
    return path


def _to_float(name: str, value: Any) -> float | None:
    """Turn a metric value (number, 0-d/1-element tensor or array) into a float; None = missing."""
    if value is None:
        return None
    if hasattr(value, "detach"):  # torch tensor
        value = value.detach().cpu()
    if hasattr(value, "numel") and value.numel() != 1:
        raise ValueError(f"metric {name!r} must be a scalar, got a tensor of shape {tuple(value.shape)}")
    if isinstance(value, np.ndarray) and value.size != 1:
        raise ValueError(f"metric {name!r} must be a scalar, got an array of shape {value.shape}")
    try:
        return float(value.item() if hasattr(value, "item") else value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"metric {name!r} must be a number, got {value!r}") from err


def _format_cell(value: float | None) -> str:
    if value is None or math.isnan(value):
        return ""
    if value.is_integer() and abs(value) < 2**53:
        return str(int(value))
    return repr(value)


def video_to_thwc(video: Any) -> np.ndarray:
    """Return a uint8 array [T, H, W, 3] from [T, H, W, C] or [T, C, H, W] (C in 1, 3).

    The channels-last reading wins when both fit (e.g. 3x3 frames).
    """
    arr = video.detach().cpu().numpy() if hasattr(video, "detach") else np.asarray(video)
    if arr.ndim != 4:
        raise ValueError(f"video must have 4 dims [T,H,W,3] or [T,3,H,W], got shape {arr.shape}")
    if arr.shape[-1] in (1, 3):
        thwc = arr
    elif arr.shape[1] in (1, 3):
        thwc = arr.transpose(0, 2, 3, 1)
    else:
        raise ValueError(f"video must be [T,H,W,3] or [T,3,H,W] (1 or 3 channels), got shape {arr.shape}")
    if thwc.dtype != np.uint8:
        if np.issubdtype(thwc.dtype, np.floating) and thwc.size and thwc.max() <= 1.0:
            thwc = thwc * 255.0
        thwc = np.clip(thwc, 0, 255).astype(np.uint8)
    if thwc.shape[-1] == 1:
        thwc = np.repeat(thwc, 3, axis=-1)
    return np.ascontiguousarray(thwc)


def encode_gif(frames_thwc: np.ndarray, fps: int) -> bytes:
    """Encode uint8 frames [T, H, W, 3] as an animated GIF (Pillow; no moviepy/ffmpeg needed)."""
    from PIL import Image

    images = [Image.fromarray(frame) for frame in frames_thwc]
    buffer = io.BytesIO()
    duration_ms = max(int(round(1000 / max(fps, 1))), 20)
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
    return buffer.getvalue()


class RunLogger:
    """Writes ``run_dir/metrics.csv`` and forwards the same data to TorchRL loggers.

    Args:
        run_dir: the run's directory (the Hydra run dir); created if missing.
        backends: any of ``"csv"`` (metrics.csv only), ``"tensorboard"``
            (events in ``run_dir/tensorboard/<exp_name>``), ``"wandb"`` (run in ``run_dir/wandb``).
            metrics.csv is always written, whatever the backends.
        exp_name: run name for TorchRL loggers.
        project, group: wandb project and group (e.g. the agent name, to group seeds).
        wandb_mode: ``"offline"`` (default; no network, upload later with ``wandb sync``),
            ``"online"`` or ``"disabled"``.
        resume: reopen an existing run_dir: keep metrics.csv and its header, continue the wandb
            run id; call :meth:`truncate_after` with the checkpoint's frame count next.
        config: run configuration (dict or OmegaConf) given to wandb and written as tensorboard text.
        columns: metrics.csv columns in order; ``"frames"`` must be first.

    Example:
        >>> logger = RunLogger("runs/x", backends=("csv", "tensorboard"))  # doctest: +SKIP
        >>> logger.log_scalars(10_000, {"fps": 812.0, "train_reward": 0.0})  # doctest: +SKIP
        >>> logger.close()  # doctest: +SKIP
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        backends: Sequence[str] | str = ("csv",),
        exp_name: str = "daqn",
        project: str = "daqn",
        group: str | None = None,
        wandb_mode: str = "offline",
        resume: bool = False,
        config: Mapping[str, Any] | Any | None = None,
        columns: Sequence[str] = DEFAULT_COLUMNS,
    ) -> None:
        backends = (backends,) if isinstance(backends, str) else tuple(backends)
        unknown = [b for b in backends if b not in BACKENDS]
        if unknown:
            raise ConfigError(f"unknown logging backend(s) {unknown}; choose from {list(BACKENDS)}")
        if wandb_mode not in ("offline", "online", "disabled"):
            raise ConfigError(f"wandb_mode must be 'offline', 'online' or 'disabled', got {wandb_mode!r}")
        columns = tuple(columns)
        if not columns or columns[0] != "frames" or len(set(columns)) != len(columns):
            raise ValueError(f"columns must start with 'frames' and have no duplicates, got {list(columns)}")
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.backends = backends
        self.exp_name = exp_name
        self.resume = resume
        self.config = _config_to_dict(config)
        self.metrics_path = self.run_dir / METRICS_FILE
        self.last_frames: int | None = None
        self._closed = False
        self.columns = self._open_metrics(columns)
        self.tensorboard = self._make_tensorboard() if "tensorboard" in backends else None
        self.wandb = self._make_wandb(project, group, wandb_mode) if "wandb" in backends else None

    # ---------------------------------------------------------------- metrics.csv
    def _open_metrics(self, columns: tuple[str, ...]) -> tuple[str, ...]:
        exists = self.metrics_path.exists() and self.metrics_path.stat().st_size > 0
        if exists and not self.resume:
            raise FileExistsError(
                f"{self.metrics_path} already exists; pass resume=True to continue that run "
                "or choose a new run_dir"
            )
        if exists:
            self._drop_partial_last_line()
            with open(self.metrics_path, newline="") as f:
                header = next(csv.reader(f), None)
            if header is not None and tuple(header) != columns and set(header) < set(columns):
                self._widen(header, columns)
            elif header is None or tuple(header) != columns:
                raise ValueError(
                    f"cannot resume {self.metrics_path}: its header {header} differs from "
                    f"the columns asked for {list(columns)}"
                )
            rows = self.read_rows()
            self.last_frames = int(float(rows[-1]["frames"])) if rows else None
            self._file = open(self.metrics_path, "a", newline="")
        else:
            self._file = open(self.metrics_path, "w", newline="")
            self._write_line(columns)
        return columns

    def _widen(self, header: list[str], columns: tuple[str, ...]) -> None:
        """Rewrite metrics.csv under the wider ``columns`` (a run resumed by a newer daqn that
        logs more), old rows keeping their values and the new columns left empty."""
        rows = self.read_rows()
        tmp = self.metrics_path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(columns), restval="", lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.metrics_path)
        print(f"{self.metrics_path}: added the columns {[c for c in columns if c not in header]} "
              "(empty in the rows before this resume)", file=sys.stderr)

    def _drop_partial_last_line(self) -> None:
        """Cut a last row left without its newline by a kill mid-write."""
        data = self.metrics_path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.metrics_path, "r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)

    def _write_line(self, cells: Iterable[str]) -> None:
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(cells)
        self._file.write(buffer.getvalue())
        self._file.flush()
        os.fsync(self._file.fileno())

    def read_rows(self) -> list[dict[str, str]]:
        """The metrics.csv rows as dicts of strings (empty string = missing)."""
        with open(self.metrics_path, newline="") as f:
            return list(csv.DictReader(f))

    def log_scalars(self, frames: int, metrics: Mapping[str, Any]) -> None:
        """Write one metrics.csv row at ``frames`` and forward the scalars to the backends.

        Args:
            frames: environment frames so far; must be larger than the previous row's.
            metrics: column name -> number (Python, numpy or 1-element tensor); columns not
                given, and None/NaN values, are left empty in the row.
        """
        self._check_open()
        frames = int(frames)
        if self.last_frames is not None and frames <= self.last_frames:
            raise ValueError(
                f"frames must increase from row to row: got {frames} after {self.last_frames} "
                f"in {self.metrics_path} (after a resume, call truncate_after(checkpoint_frames) first)"
            )
        if "frames" in metrics:
            raise ValueError("log_scalars: pass frames as the first argument, not inside metrics")
        unknown = [k for k in metrics if k not in self.columns]
        if unknown:
            raise ValueError(f"unknown metric(s) {unknown} for {self.metrics_path}; columns are {list(self.columns[1:])}")
        values = {k: _to_float(k, v) for k, v in metrics.items()}
        self._write_line([str(frames)] + [_format_cell(values.get(c)) for c in self.columns[1:]])
        self.last_frames = frames
        present = {k: v for k, v in values.items() if v is not None and not math.isnan(v)}
        if self.tensorboard is not None:
            self.tensorboard.log_metrics(present, step=frames)
        if self.wandb is not None and present:
            self.wandb.log_metrics(present, step=frames)

    def truncate_after(self, frames: int) -> int:
        """Drop metrics.csv rows with ``frames`` greater than the checkpoint's; returns rows dropped.

        The header and the kept rows stay byte-for-byte; tensorboard hides its events after
        ``frames`` too (a purge marker). wandb history cannot be rewound offline: the resumed run
        logs on the same run id and the new values at repeated steps come last.
        """
        self._check_open()
        frames = int(frames)
        self._file.flush()
        with open(self.metrics_path, "rb") as f:
            lines = f.read().split(b"\n")
        rows = [line for line in lines[1:] if line]
        offset = len(lines[0]) + 1  # byte offset just after the header
        kept_frames = None
        kept = 0
        for line in rows:
            row_frames = int(float(line.split(b",", 1)[0]))
            if row_frames > frames:
                break
            kept_frames = row_frames
            kept += 1
            offset += len(line) + 1
        dropped = len(rows) - kept
        if dropped:
            self._file.close()
            with open(self.metrics_path, "r+b") as f:
                f.truncate(offset)
                f.flush()
                os.fsync(f.fileno())
            self._file = open(self.metrics_path, "a", newline="")
        self.last_frames = kept_frames
        if self.tensorboard is not None:
            _tensorboard_purge_after(self.tensorboard.experiment, frames)
        return dropped

    # ---------------------------------------------------------------- media
    def log_image(self, name: str, png_path: str | os.PathLike, frames: int) -> None:
        """Log a PNG (e.g. the abstract graph) at ``frames``.

        csv keeps a copy in ``run_dir/images/<name>_<frames>.png``; tensorboard and wandb get the image.
        """
        self._check_open()
        png_path = Path(png_path)
        if not png_path.is_file():
            raise FileNotFoundError(f"log_image({name!r}): no image file at {png_path}")
        target = self.run_dir / "images" / f"{_safe(name)}_{int(frames)}.png"
        target.parent.mkdir(exist_ok=True)
        if png_path.resolve() != target.resolve():
            shutil.copyfile(png_path, target)
        if self.tensorboard is not None:
            from PIL import Image

            image = np.asarray(Image.open(png_path).convert("RGB"))
            self.tensorboard.experiment.add_image(name, image, global_step=int(frames), dataformats="HWC")
        if self.wandb is not None:
            import wandb

            self.wandb.experiment.log({name: wandb.Image(str(png_path)), "step": int(frames)})

    def log_video(self, name: str, frames_uint8: Any, step: int, fps: int = 15) -> Path:
        """Log an evaluation video given as [T, H, W, 3] or [T, 3, H, W] uint8 frames.

        Always saves ``run_dir/videos/<name>_<step>.gif`` (Pillow) and returns its path;
        tensorboard gets the same GIF as a video summary, wandb the GIF file.
        """
        self._check_open()
        thwc = video_to_thwc(frames_uint8)
        if thwc.shape[0] == 0:
            raise ValueError(f"log_video({name!r}): the video has no frames")
        gif = encode_gif(thwc, fps)
        path = self.run_dir / "videos" / f"{_safe(name)}_{int(step)}.gif"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(gif)
        if self.tensorboard is not None:
            from tensorboard.compat.proto.summary_pb2 import Summary

            _, h, w, c = thwc.shape
            image = Summary.Image(height=h, width=w, colorspace=c, encoded_image_string=gif)
            writer = self.tensorboard.experiment
            writer.file_writer.add_summary(Summary(value=[Summary.Value(tag=name, image=image)]), int(step))
        if self.wandb is not None:
            import wandb

            self.wandb.experiment.log({name: wandb.Video(str(path), format="gif"), "step": int(step)})
        return path

    # ---------------------------------------------------------------- backends
    def _make_tensorboard(self):
        from torchrl.record.loggers import TensorboardLogger

        logger = TensorboardLogger(exp_name=self.exp_name, log_dir=str(self.run_dir / "tensorboard"))
        if self.config:
            logger.experiment.add_text("config", "```\n" + json.dumps(self.config, indent=2, default=str) + "\n```")
        return logger

    def _make_wandb(self, project: str, group: str | None, mode: str):
        wandb_dir = self.run_dir / "wandb"
        wandb_dir.mkdir(exist_ok=True)
        os.environ["WANDB_MODE"] = mode
        os.environ["WANDB_DIR"] = str(self.run_dir)
        os.environ.setdefault("WANDB_SILENT", "true")
        import wandb
        from torchrl.record.loggers import WandbLogger

        id_file = self.run_dir / WANDB_ID_FILE
        run_id = id_file.read_text().strip() if self.resume and id_file.exists() else secrets.token_hex(4)
        logger = WandbLogger(
            exp_name=self.exp_name,
            offline=mode == "offline",
            save_dir=str(self.run_dir),
            id=run_id,
            project=project,
            group=group,
            config=self.config or None,
            mode=mode,
            log_env_packages=False,
            settings=wandb.Settings(console="off", x_disable_stats=True, x_disable_meta=True),
        )
        os.environ["WANDB_MODE"] = mode  # TorchRL rewrites it to the legacy alias "dryrun"
        id_file.write_text(run_id + "\n")
        if mode == "offline":
            run_path = Path(logger.experiment.dir).parent
            print(f"[daqn] wandb offline run in {run_path}; upload later with: wandb sync {run_path}")
        return logger

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"RunLogger for {self.run_dir} is closed")

    def close(self) -> None:
        """Flush and close metrics.csv and every backend (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        self._file.close()
        if self.tensorboard is not None:
            self.tensorboard.close()
        if self.wandb is not None:
            self.wandb.close()

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _tensorboard_purge_after(writer, frames: int) -> None:
    """Tell TensorBoard to hide events with step > frames (what ``SummaryWriter(purge_step=)`` does)."""
    from tensorboard.compat.proto.event_pb2 import Event, SessionLog

    writer.file_writer.add_event(Event(step=frames + 1, session_log=SessionLog(status=SessionLog.START)))
    writer.flush()


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


def _config_to_dict(config: Any) -> dict[str, Any]:
    if config is None:
        return {}
    if not isinstance(config, Mapping):
        try:
            from omegaconf import OmegaConf

            return OmegaConf.to_container(config, resolve=True)  # type: ignore[return-value]
        except Exception as err:  # noqa: BLE001
            raise TypeError(f"config must be a dict or an OmegaConf config, got {type(config).__name__}") from err
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(config, DictConfig):
            return OmegaConf.to_container(config, resolve=True)  # type: ignore[return-value]
    except ImportError:
        pass
    return dict(config)
