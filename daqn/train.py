"""daqn-train: the Hydra entry point.

Components are built from the config above the loop; the loop itself collects, stores and
updates, evaluates, logs and checkpoints, and stays short. Run ``daqn-train --help`` for the
config groups, e.g. ``daqn-train env=toy_mr total_frames=5000000 seed=3`` or
``daqn-train -m env=four_rooms,toy_mr seed=0,1,2``.
"""
from __future__ import annotations

import json
import math
import os
import random
import sys
import time
import traceback
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from daqn.checkpoint import ReplayInCheckpoints, StopRequest, rng_state, set_rng_state
from daqn.config import register_configs
from daqn.errors import UsageError
from daqn.logging import DEFAULT_COLUMNS, RunLogger, write_run_info
from daqn.metrics import EpisodeTracker, RateMeter
from daqn.planner.planner import HeadCapacityError
from daqn.run_dir import OpenedRun, open_run

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
# the planner's exploration state last: what a dashboard needs to tell a stuck run from a slow one
METRIC_COLUMNS = [*DEFAULT_COLUMNS, "explore_options_left", "stranded_runs", "explore_rounds", "eval_reward_greedy"]
EVAL_SEED_OFFSET = 1_000_003  # the evaluation env's seed is the run's seed plus this
register_configs()


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def flush_denormals() -> None:
    """Treat subnormal floats as zero on this CPU thread.

    Why: optimizer state of weights that rarely see a gradient decays into subnormal floats,
    which x86 CPUs handle ~10x slower; Adam's step grew to 40% of a frame by 400k frames on Toy
    MR. Only values below 1.2e-38 change. (Kept out of :func:`run`: a ``torch`` global there
    makes cloudpickle, in Hydra's joblib launcher, try to ship ``torch.backends``.)
    """
    torch.set_flush_denormal(True)


def eval_episode_limit(env_cfg: DictConfig, max_episode_steps: int | None) -> dict:
    """The env keyword that cuts evaluation episodes at ``max_episode_steps`` agent steps (the
    original code's 4,500), or nothing when the protocol keeps the env's own limit."""
    if max_episode_steps is None:
        return {}
    if "frame_skip" in env_cfg:  # Atari counts emulator frames
        return {"max_episode_frames": int(max_episode_steps) * int(env_cfg.frame_skip)}
    return {"max_steps": int(max_episode_steps)}


def build_envs(cfg: DictConfig):
    """The training env (``collector.num_envs`` copies) and a separate evaluation env, whose
    episodes end where the evaluation protocol says (``eval.max_episode_steps``)."""
    extra = {}
    if cfg.collector.num_envs > 1:
        extra = {"num_envs": cfg.collector.num_envs, "parallel": cfg.collector.parallel}
    env = instantiate(cfg.env, seed=cfg.seed, _recursive_=False, **extra)
    eval_env = instantiate(cfg.env, seed=cfg.seed + EVAL_SEED_OFFSET, _recursive_=False,
                           **eval_episode_limit(cfg.env, cfg.eval.get("max_episode_steps")))
    return env, eval_env


def record_video(agent, cfg: DictConfig, logger: RunLogger, frames: int) -> None:
    """A short greedy evaluation rendered in colour (``render_mode="rgb_array"``), logged as a GIF."""
    env = instantiate(cfg.env, seed=cfg.seed + 7, render_mode="rgb_array", _recursive_=False)
    base = env.base_env  # a GymEnv: unknown attributes (``render``) reach the gym env it wraps
    images = []
    agent.evaluate(env, cfg.logger.video_frames, cfg.eval.epsilon, on_step=lambda td: images.append(base.render()))
    env.close()
    if images:
        logger.log_video("eval_video", np.stack(images), frames)


def draw_graph_safely(agent, path: Path) -> str | None:
    """``agent.draw_graph(path)``, where a failing picture warns instead of ending the run.

    Why: a layout dependency missing at 500 abstract states ended a 1M-frame run; the graph is a
    view of the planner, not part of training.
    """
    try:
        return agent.draw_graph(path)
    except Exception as err:  # noqa: BLE001 - any plotting failure
        print(f"warning: abstract graph not drawn ({type(err).__name__}: {err})", file=sys.stderr)
        return None


def next_multiple(frames: int, every: int) -> int:
    return (frames // every + 1) * every


def user_error(err: BaseException) -> BaseException | None:
    """The user's mistake behind ``err`` (Hydra's ``instantiate`` wraps what a constructor
    raised), or None when ``err`` is a bug."""
    while err is not None:
        if isinstance(err, (UsageError, FileNotFoundError)):
            return err
        err = err.__cause__
    return None


def run(cfg: DictConfig, run_dir: Path) -> dict:
    """Train one agent in ``run_dir``; returns the final metrics row.

    The directory is checked and locked first (:func:`daqn.run_dir.open_run`): a refused launch
    raises :class:`~daqn.errors.UsageError` and leaves it as it was.
    """
    opened = open_run(cfg, run_dir)
    try:
        return train(cfg, opened)
    finally:
        opened.close()


def log_traceback(run_dir: Path) -> Path:
    """Append the exception being handled to ``RUN_DIR/train.log`` (not to the console)."""
    path = run_dir / "train.log"
    with open(path, "a") as f:
        f.write(traceback.format_exc())
    return path


def train(cfg: DictConfig, opened: OpenedRun) -> dict:
    run_dir, ckpt = opened.run_dir, opened.checkpointer
    seed_everything(cfg.seed)
    flush_denormals()
    device = resolve_device(cfg.device)
    env, eval_env = build_envs(cfg)
    # Atari counts emulator frames (the paper's 50M); one agent step is frame_skip of them.
    frames_per_step = int(cfg.env.get("frame_skip", 1))
    agent = instantiate(cfg.agent, env=env, device=device, seed=cfg.seed, _recursive_=False)
    opened.commit(cfg)  # everything checked: from here on the run directory is written
    logger = RunLogger(
        run_dir, columns=METRIC_COLUMNS, backends=tuple(cfg.logger.backends),
        exp_name=run_dir.name, project=cfg.logger.project,
        group=cfg.logger.group or f"{cfg.env.name}-{cfg.agent.name}",
        wandb_mode=cfg.logger.wandb_mode, resume=cfg.resume,
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    write_run_info(run_dir, agent=cfg.agent.name, seed=cfg.seed, env=cfg.env.name)
    tracker, meter = EpisodeTracker(), RateMeter()
    frames, eval_reward = 0, math.nan
    if opened.state is not None:
        state = opened.state
        agent.load_state_dict(state["agent"])
        tracker.load_state_dict(state["tracker"])
        set_rng_state(state["rng"])
        frames, eval_reward = state["frames"], state["eval_reward"]
        logger.truncate_after(frames)
        kept = ""
        if "learner" in state["agent"]:
            kept = (" with its replay" if "replay" in state["agent"] else
                    " without its replay (a periodic checkpoint over checkpoint.replay_max_bytes, not due"
                    " to hold it by checkpoint.replay_time_share: the L0 refills it)")
        print(f"resumed {run_dir} at frame {frames}{kept}")
    elif cfg.resume:  # killed before its first checkpoint and metrics row: start over here
        print(f"resume=true but {run_dir} has no checkpoint yet: starting at frame 0")
    meter.frames0 = frames
    next_eval = next_multiple(frames, cfg.eval.every_frames)
    eval_steps = max(cfg.eval.frames // frames_per_step, 1)  # agent steps per evaluation
    next_log = next_multiple(frames, cfg.logger.every_frames)
    next_ckpt = next_multiple(frames, cfg.checkpoint.every_frames)
    next_graph = next_multiple(frames, cfg.logger.graph_every_frames)

    saved = {"frames": None, "whole": False}  # the newest checkpoint's frame and whether it holds the replay
    replay_keeping = ReplayInCheckpoints(cfg.checkpoint.replay_time_share)

    def save_checkpoint(last: bool = False):
        """A checkpoint at ``frames``; the last one of a run is skipped when a periodic one at the
        same frame already holds everything (else ``checkpoint.prev.pt`` would be the same state)."""
        if last and saved["frames"] == frames and saved["whole"]:
            return
        start = time.monotonic()
        limit = cfg.checkpoint.replay_max_bytes
        if last or replay_keeping.due(start):
            limit = max(limit, cfg.checkpoint.replay_max_bytes_on_stop)
        agent_state = agent.state_dict(replay_max_bytes=limit)
        ckpt.save({
            "frames": frames, "eval_reward": eval_reward, "agent": agent_state,
            "tracker": tracker.state_dict(), "rng": rng_state(),
            "config": OmegaConf.to_container(cfg, resolve=True),
        })
        held, end = "replay" in agent_state, time.monotonic()
        replay_keeping.saved(end, end - start, held_replay=held)
        saved.update(frames=frames, whole="learner" not in agent_state or held)

    collector = agent.make_collector(
        env, frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=max(math.ceil((cfg.total_frames - frames) / frames_per_step), 0),
    )
    bar = tqdm(total=cfg.total_frames, initial=frames, unit="frame", disable=not cfg.progress,
               dynamic_ncols=True, file=sys.stdout)
    losses, train_returns, row = [], [], {}
    with StopRequest() as stop:  # SIGTERM / SIGINT: stop after this batch, with a checkpoint
        try:
            for batch in collector:
                frames += batch.numel() * frames_per_step
                tracker.update(batch)
                losses += agent.observe(batch)
                row = {}
                if frames >= next_eval:
                    eval_reward = agent.evaluate(eval_env, eval_steps, cfg.eval.epsilon)
                    row["eval_reward"] = eval_reward
                    if cfg.eval.greedy and cfg.eval.epsilon > 0:
                        row["eval_reward_greedy"] = agent.evaluate(eval_env, eval_steps, 0.0)
                    if cfg.logger.video:
                        record_video(agent, cfg, logger, frames)
                    next_eval = next_multiple(frames, cfg.eval.every_frames)
                train_returns += tracker.drain_returns()
                if row or frames >= next_log or frames >= cfg.total_frames:
                    row.update(agent.stats())
                    row.update(fps=meter.rate(frames),
                               train_reward=np.mean(train_returns) if train_returns else None,
                               rooms_discovered=len(tracker.rooms),
                               loss=np.mean(losses) if losses else None)
                    logger.log_scalars(frames, row)
                    losses, train_returns = [], []
                    next_log = next_multiple(frames, cfg.logger.every_frames)
                if frames >= next_graph:
                    png = draw_graph_safely(agent, run_dir / "plots" / "abstract_graph.png")
                    if png is not None:
                        logger.log_image("abstract_graph", png, frames)
                    next_graph = next_multiple(frames, cfg.logger.graph_every_frames)
                if frames >= next_ckpt:
                    save_checkpoint()
                    next_ckpt = next_multiple(frames, cfg.checkpoint.every_frames)
                bar.update(batch.numel() * frames_per_step)
                bar.set_postfix(rooms=len(tracker.rooms), eval=f"{eval_reward:.2f}", refresh=False)
                if cfg.stop_at_eval_reward is not None and eval_reward >= cfg.stop_at_eval_reward:
                    break
                if stop.received:
                    break
        except (FloatingPointError, HeadCapacityError) as err:  # the state is not worth saving
            bar.close()
            logger.close()
            good = ckpt.last_good()
            raise SystemExit(
                f"training stopped at frame {frames}: {err}. The last good checkpoint is kept at "
                f"{good if good else '(none written yet)'}"
            ) from err
        except Exception as err:
            bar.close()
            log = log_traceback(run_dir)
            try:
                save_checkpoint(last=True)
                kept = f"a last checkpoint is at {ckpt.path}"
            except Exception as save_err:  # noqa: BLE001 - the first error is the one to report
                kept = (f"no last checkpoint ({type(save_err).__name__}: {save_err}); the last good one is "
                        f"{ckpt.last_good()}")
            logger.close()
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            raise SystemExit(
                f"training stopped at frame {frames} by {type(err).__name__}: {err}. {kept}; the traceback "
                f"is in {log}; continue with the same command plus resume=true"
            ) from err
        finally:
            collector.shutdown()
    bar.close()
    save_checkpoint(last=True)
    if stop.received:
        logger.close()
        print(f"\n{stop.received}: stopped at frame {frames}, checkpoint {ckpt.path}; continue with the same "
              f"command plus resume=true", flush=True)
        sys.exit(stop.exit_code)
    png = draw_graph_safely(agent, run_dir / "plots" / "abstract_graph.png")
    logger.close()
    summary = {"frames": frames, "eval_reward": eval_reward, "rooms_discovered": len(tracker.rooms)}
    print(f"\nrun finished: {json.dumps(summary)}")
    print(f"  metrics:    {logger.metrics_path}")
    print(f"  checkpoint: {ckpt.path}")
    if png is not None:
        print(f"  graph:      {png}")
    print(f"  plot:       daqn-plot {run_dir} --out {run_dir / 'plots' / 'curves.png'}")
    return summary


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _hydra_main(cfg: DictConfig) -> float:
    try:
        summary = run(cfg, Path(HydraConfig.get().runtime.output_dir))
    except Exception as err:
        mistake = user_error(err)
        if mistake is None or os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"daqn-train: error: {mistake}", file=sys.stderr)
        sys.exit(2)
    return summary["eval_reward"]


def main():
    """``daqn-train``. The configs live in the repository's top-level ``conf/``, beside the package:
    an install that is not editable has none, so say so instead of Hydra's missing-directory trace."""
    chosen = any(arg.startswith(("--config-path", "-cp", "--config-dir", "-cd")) for arg in sys.argv[1:])
    if not Path(CONF_DIR).is_dir() and not chosen:
        sys.exit(
            f"daqn-train: no config directory at {CONF_DIR}. daqn-train reads the repository's conf/; "
            f"install from a checkout with `pip install -e .` (or `make run`), or pass --config-path DIR"
        )
    return _hydra_main()


if __name__ == "__main__":
    main()
