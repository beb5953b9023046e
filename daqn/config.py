"""Structured Hydra schemas: every config key is declared here, so a misspelt key fails at start-up.

The YAML files under ``conf/`` only fill in values; each config group's files extend the schema
stored below (``defaults: [grid_schema, _self_]`` and so on).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from daqn.errors import ConfigError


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
    # an option's outcome distribution: "pooled" over the states it applies to (the paper) or
    # "per_state", shrunk towards each state's own runs (daqn/planner/value_iteration.py)
    outcomes: str = "pooled"
    # a known option's outcome into a never-seen state: "stay" (worth no move) or "predicted" (the
    # state joins the model, so the planner plans through key configurations not walked yet)
    unseen_states: str = "stay"
    # the options evaluation runs plan over: "known" (m tries) or "tried" (every option tried, with
    # its empirical outcomes, as the original implementation evaluates; daqn/planner/value_iteration.py)
    eval_options: str = "known"
    # an option still weak after m_weak tries: "write_off" (known with what its runs showed, for
    # good) or "retry" (more tries after a rest, daqn/planner/strategies.py)
    weak_options: str = "write_off"
    # an option's change of a counter attribute (keys held): "absolute" values (the paper: "open
    # the door holding exactly one key") or "counted" amounts ("spend one key", holding one or
    # more; daqn/planner/diffs.py)
    option_diffs: str = "absolute"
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
    # how L0 picks its action from the Q-values: "epsilon_greedy" (the paper) or "no_repeat" (the
    # best of the actions tried least often from this observation in the option run: no greedy
    # loops, daqn/envs/repeat_guard.py)
    acting: str = "epsilon_greedy"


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
    """An evaluation protocol (the ``eval`` config group: quick, paper, original)."""

    protocol: str = "paper"  # the group's name, for tables and plots
    every_frames: int = 1_000_000
    frames: int = 500_000
    epsilon: float = 0.01
    # evaluation episodes end after this many agent steps (the original code: 4,500); None: the
    # env's own limit (env.max_steps, env.max_episode_frames)
    max_episode_steps: Optional[int] = None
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
    # periodic checkpoints take a replay over replay_max_bytes (up to replay_max_bytes_on_stop)
    # when writing it costs at most this share of the wall time since the last checkpoint that
    # held it (0: never): a killed run resumes with its L0's data (daqn.checkpoint.ReplayInCheckpoints)
    replay_time_share: float = 0.05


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


# dotted key -> (test, what the value must be); keys absent from a config (another agent or env
# kind) are skipped. None passes where the schema allows it (Optional).
_AT_LEAST_1 = (lambda v: v >= 1, "an integer >= 1")
_AT_LEAST_0 = (lambda v: v >= 0, "a number >= 0")
_POSITIVE = (lambda v: v > 0, "a number > 0")
_UNIT = (lambda v: 0 <= v <= 1, "a number in [0, 1]")
DOMAINS = {
    "total_frames": _AT_LEAST_1, "seed": (lambda v: 0 <= v < 2**32, "an integer in [0, 2**32)"),
    "collector.num_envs": _AT_LEAST_1, "collector.frames_per_batch": _AT_LEAST_1,
    "eval.every_frames": _AT_LEAST_1, "eval.frames": _AT_LEAST_1, "eval.epsilon": _UNIT,
    "eval.max_episode_steps": _AT_LEAST_1,
    "logger.every_frames": _AT_LEAST_1, "logger.graph_every_frames": _AT_LEAST_1,
    "logger.video_frames": _AT_LEAST_1,
    "checkpoint.every_frames": _AT_LEAST_1, "checkpoint.replay_max_bytes": _AT_LEAST_0,
    "checkpoint.replay_max_bytes_on_stop": _AT_LEAST_0,
    "checkpoint.replay_time_share": (lambda v: 0 <= v < 1, "a number in [0, 1)"),
    "env.step_cap": _AT_LEAST_1, "env.lives": _AT_LEAST_1, "env.max_steps": _AT_LEAST_1,
    "env.repeat_action_probability": _UNIT, "env.frame_skip": _AT_LEAST_1, "env.noop_max": _AT_LEAST_0,
    "env.frame_stack": _AT_LEAST_1, "env.max_episode_frames": _AT_LEAST_1,
    "agent.planner.m": _AT_LEAST_1, "agent.planner.n_explore": _AT_LEAST_0, "agent.planner.gamma": _UNIT,
    "agent.planner.vi_tol": _POSITIVE, "agent.planner.eval_fraction": _UNIT,
    "agent.planner.success_window": _AT_LEAST_1, "agent.planner.min_epsilon": _UNIT,
    "agent.planner.m_weak": _AT_LEAST_1, "agent.planner.weak_success": _UNIT,
    "agent.network.head_capacity": _AT_LEAST_1, "agent.network.hidden": _AT_LEAST_1,
    "agent.replay.capacity": _AT_LEAST_1, "agent.optim.lr": _POSITIVE,
    "agent.learner.batch_size": _AT_LEAST_1, "agent.learner.update_every": _AT_LEAST_1,
    "agent.learner.learning_starts": _AT_LEAST_0, "agent.learner.target_update_every": _AT_LEAST_1,
    "agent.learner.grad_clip": _POSITIVE, "agent.learner.gamma": _UNIT, "agent.learner.beta": _UNIT,
    "agent.learner.action_gap": _UNIT, "agent.relabel_fraction": _UNIT, "agent.success_fraction": _UNIT,
    "agent.epsilon_start": _UNIT, "agent.epsilon_end": _UNIT, "agent.epsilon_frames": _AT_LEAST_1,
    "agent.eval_epsilon": _UNIT, "agent.intrinsic_beta": _AT_LEAST_0,
}

# what a resume may change: how long, how often and how it is evaluated (the evaluation's own
# planning included: evaluations leave the run as it was), logged and saved, where it runs, and
# room for more L0 heads (a run stopped by HeadCapacityError resumes with a larger value)
MAY_CHANGE_ON_RESUME = ("total_frames", "resume", "progress", "device", "stop_at_eval_reward",
                        "agent.network.head_capacity", "agent.planner.eval_options", "eval.", "logger.",
                        "checkpoint.")


def _flatten(values: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(values, dict):
        flat = {}
        for key, value in values.items():
            flat.update(_flatten(value, f"{prefix}{key}."))
        return flat or {prefix[:-1]: {}}
    return {prefix[:-1]: values}


def validate(cfg: DictConfig) -> None:
    """Refuse any numeric key outside its domain (:data:`DOMAINS`), naming the key and the value.

    Why: ``total_frames=0`` wrote a 126 MB checkpoint of nothing and ``collector.num_envs=0``
    failed deep in TorchRL; a bad value should stop the run before it touches the run directory.
    """
    flat = _flatten(OmegaConf.to_container(cfg, resolve=True))
    bad = []
    for key, (ok, what) in DOMAINS.items():
        if key not in flat or flat[key] is None:
            continue
        value = flat[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value or not ok(value):
            bad.append(f"{key}={value!r} (must be {what})")
    if bad:
        raise ConfigError("invalid config: " + "; ".join(bad))


def resume_differences(saved: dict, requested: DictConfig) -> list[str]:
    """The keys whose values differ between a checkpoint's config and the one asked for now,
    outside :data:`MAY_CHANGE_ON_RESUME`, as ``key: saved -> requested`` lines.

    The saved config is first completed with the current schema's defaults
    (:func:`saved_run_config`), so a key added to daqn since the checkpoint was written counts as
    changed only when it is set to something other than its default.
    """
    before = _flatten(OmegaConf.to_container(saved_run_config(saved), resolve=True))
    after = _flatten(OmegaConf.to_container(requested, resolve=True))
    lines = []
    for key in sorted(set(before) | set(after)):
        if any(key == p or (p.endswith(".") and key.startswith(p)) for p in MAY_CHANGE_ON_RESUME):
            continue
        old, new = before.get(key, "(absent)"), after.get(key, "(absent)")
        if old != new:
            lines.append(f"{key}: {old!r} -> {new!r}")
    return lines


def per_env(name: str, table: Any, otherwise: Any) -> Any:
    """``${per_env:${env.name}, {four_rooms: 20}, 100}``: a preset's value for the env named
    ``name``, else ``otherwise``. Keyed on the env's name, so a user's env YAML of another file
    name but ``name: toy_mr`` gets Toy MR's settings; a command-line override replaces the
    whole expression."""
    return table.get(str(name), otherwise)


def register_configs() -> None:
    """Store the schemas so the YAML files under conf/ can extend them (and the ``per_env`` resolver
    the agent presets use)."""
    OmegaConf.register_new_resolver("per_env", per_env, replace=True)
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="env", name="grid_schema", node=GridEnvConfig)
    cs.store(group="env", name="atari_schema", node=AtariEnvConfig)
    cs.store(group="agent", name="daqn_schema", node=DAQNAgentConfig)
    cs.store(group="agent", name="baseline_schema", node=BaselineAgentConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
