"""Structured Hydra schemas: every config key is declared here, so a misspelt key fails at start-up.

The YAML files under ``conf/`` only fill in values; each config group's files extend the schema
stored below (``defaults: [grid_schema, _self_]`` and so on).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf


# --------------------------------------------------------------------------- env
@dataclass
class GridEnvConfig:
    """Four Rooms / Toy MR (``daqn.envs.make_env``)."""

    _target_: str = "daqn.envs.make_env"
    name: str = MISSING
    map_file: Optional[str] = None
    sector_file: Optional[str] = None
    obs_mode: str = "grid"
    lives: int = 1
    max_steps: Optional[int] = 10_000  # null: no limit
    repeat_action_probability: float = 0.0
    step_cap: int = 500
    abstraction: Optional[Any] = None


@dataclass
class AtariEnvConfig:
    """Montezuma's Revenge / Venture through ALE (``daqn.envs.atari.make_atari_env``)."""

    _target_: str = "daqn.envs.make_env"
    name: str = MISSING
    frame_skip: int = 4
    noop_max: int = 30
    repeat_action_probability: float = 0.0
    frame_stack: int = 4
    single_life: bool = False
    life_loss_ends_option: bool = True
    step_cap: int = 500
    max_episode_frames: int = 108_000
    abstraction: Optional[Any] = None


# ------------------------------------------------------------------------- agent
@dataclass
class PlannerConfig:
    m: int = 100
    n_explore: int = 100
    rmax: float = 1.0
    gamma: float = 0.99
    vi_tol: float = 1e-4
    eval_fraction: float = 0.1
    success_window: int = 10
    min_epsilon: float = 0.01
    # tries an option whose recent evaluation success is below weak_success keeps its R-Max value
    # (daqn/planner/value_iteration.py); None = m, the paper
    m_weak: Optional[int] = None
    weak_success: float = 0.5
    # who shares a state's N_explore explore runs: "state" (its own, the paper) or "local" (states
    # that differ only in objects of other locations, daqn/planner/explore_scope.py)
    explore_scope: str = "state"
    # runs of a known option from a state for which an outcome into a never-seen state keeps the
    # R-Max value (daqn/planner/value_iteration.py); 0 = never, the paper
    novel_tries: int = 0
    # whose recent evaluation runs set an option run's L0 epsilon: "option" (all of the option's,
    # the paper) or "start_state" (those from the run's start state, daqn/planner/planner.py)
    epsilon_scope: str = "option"
    # attributes that are one attribute of the paper in option differences ("location")
    joint_attributes: List[str] = field(default_factory=lambda: ["room", "sector"])


@dataclass
class NetworkConfig:
    head_capacity: int = 300
    hidden: int = 256
    # a new option's head: "fresh" (its own random init) or "sibling" (a copy of the trained head
    # of the same move under another inventory, daqn/agents/head_init.py); the paper: fresh
    head_init: str = "fresh"


@dataclass
class ReplayConfig:
    capacity: int = 1_000_000
    sampler: str = "uniform"
    storage: str = "memory"
    scratch_dir: Optional[str] = None


@dataclass
class OptimConfig:
    name: str = "rmsprop"
    lr: float = 2.5e-4


@dataclass
class LearnerConfig:
    batch_size: int = 32
    update_every: int = 4
    learning_starts: int = 5_000
    target_update_every: int = 30_000
    grad_clip: float = 10.0
    gamma: float = 0.99
    beta: float = 0.1
    action_gap: float = 0.0  # advantage-learning alpha (Bellemare et al. 2016); the paper: 0
    # clamp of the bootstrapped value, e.g. [0, 1] for option rewards (daqn/agents/loss.py); the paper: none
    value_bounds: Optional[List[float]] = None


@dataclass
class DAQNAgentConfig:
    _target_: str = "daqn.agents.daqn_agent.DAQNAgent"
    name: str = "daqn"
    l0: str = "dqn"  # "dqn" or "oracle" (perfect skills, grid worlds only)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    # share of each L0 batch replayed for another option of the same abstract state
    # (daqn/agents/relabel.py); 0 = the paper (each head learns from its own runs)
    relabel_fraction: float = 0.0
    # share of each L0 batch drawn from runs that reached a known option's goal, one (start state,
    # goal) pair at a time (daqn/agents/success_replay.py); 0 = the paper
    success_fraction: float = 0.0


@dataclass
class BaselineAgentConfig:
    """Double DQN + MMC (``ddqn``) and its pseudo-count variant (``im``)."""

    _target_: str = "daqn.agents.baselines.DDQNAgent"
    name: str = "ddqn"
    epsilon_start: float = 1.0
    epsilon_end: float = 0.01
    epsilon_frames: int = 1_000_000
    eval_epsilon: float = 0.01
    intrinsic_beta: float = 0.0  # > 0 switches the pseudo-count bonus on (agent=im)
    network: NetworkConfig = field(default_factory=lambda: NetworkConfig(head_capacity=1))
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)


# ------------------------------------------------------------------------ logger
@dataclass
class LoggerConfig:
    backends: List[str] = field(default_factory=lambda: ["csv"])
    project: str = "daqn"
    group: Optional[str] = None
    wandb_mode: str = "offline"
    every_frames: int = 5_000
    graph_every_frames: int = 100_000
    video: bool = False  # log a greedy evaluation video (GIF) after each evaluation
    video_frames: int = 300


# ------------------------------------------------------------------------- train
@dataclass
class EvalConfig:
    every_frames: int = 1_000_000
    frames: int = 500_000
    epsilon: float = 0.01
    # also evaluate with a greedy L0 (epsilon 0) for as many frames, logged as eval_reward_greedy:
    # in single-life grid worlds a random step next to a trap ends the episode
    greedy: bool = False


@dataclass
class CheckpointConfig:
    every_frames: int = 100_000
    # the replay goes into periodic checkpoints up to this size (they must stay quick to write)
    replay_max_bytes: int = 256 * 2**20
    # ... and into the last checkpoint of a stopped or finished run up to this one: a run
    # stopped for the night resumes with its L0's data (1M grid transitions are about 0.8 GB)
    replay_max_bytes_on_stop: int = 4 * 2**30


@dataclass
class CollectorConfig:
    num_envs: int = 1
    parallel: bool = True
    frames_per_batch: int = 32


@dataclass
class TrainConfig:
    env: Any = MISSING
    agent: Any = MISSING
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    total_frames: int = 50_000_000
    device: str = "auto"
    resume: bool = False
    progress: bool = True
    stop_at_eval_reward: Optional[float] = None
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)


def saved_run_config(saved: dict) -> DictConfig:
    """A checkpoint's run config in the current schema: keys added since it was written come at
    their defaults and keys since removed are dropped, so the tools load runs of older versions."""
    def defaults(schema) -> dict:
        return OmegaConf.to_container(OmegaConf.structured(schema))

    def known(values: dict, schema: dict) -> dict:
        return {k: known(v, schema[k]) if isinstance(v, dict) and isinstance(schema[k], dict) else v
                for k, v in values.items() if k in schema}

    agent, env = saved.get("agent", {}), saved.get("env", {})
    base = defaults(TrainConfig)
    base["agent"] = defaults(DAQNAgentConfig if str(agent.get("_target_", "")).endswith("DAQNAgent")
                             else BaselineAgentConfig)
    base["env"] = defaults(AtariEnvConfig if "frame_skip" in env else GridEnvConfig)
    return OmegaConf.merge(OmegaConf.create(base), OmegaConf.create(known(saved, base)))


def register_configs() -> None:
    """Store the schemas so the YAML files under conf/ can extend them."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="env", name="grid_schema", node=GridEnvConfig)
    cs.store(group="env", name="atari_schema", node=AtariEnvConfig)
    cs.store(group="agent", name="daqn_schema", node=DAQNAgentConfig)
    cs.store(group="agent", name="baseline_schema", node=BaselineAgentConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
