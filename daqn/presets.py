"""The agent presets as a function: ``daqn.make_agent(env)`` builds what daqn-train would build.

``make_agent(env)`` composes the agent preset ``conf/agent/<preset>.yaml`` with Hydra, as
``daqn-train agent=<preset>`` does (the ``${per_env:...}`` values are looked up by ``env_name``;
an env of your own, ``env_name=None``, gets each preset's defaults), applies your overrides and
instantiates the agent for ``env``. Drive it like daqn-train's loop::

    agent = make_agent(env, **{"planner.m": 10, "learner.learning_starts": 500})
    for batch in agent.make_collector(env, frames_per_batch=32, total_frames=20_000):
        agent.observe(batch)
    agent.evaluate(eval_env, frames=2_000)

Overrides are keyword arguments named by agent keys (the keys of ``daqn.config.DAQNAgentConfig``):
dotted ones through ``**{"planner.m": 10}``, or a whole node's keys as a dict,
``planner={"m": 10}``. A misspelt key or a value of the wrong type is refused.

Library layer: this module does not import ``daqn.train`` (the app layer); it reads the same
``conf/`` directory (``CONF_DIR`` here equals ``daqn.train.CONF_DIR``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from daqn.errors import ConfigError, UsageError

__all__ = ["make_agent", "preset_config", "available_presets", "CONF_DIR"]

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
OWN_ENV_NAME = "custom"  # the env name a preset's per-env tables do not know: every default


def available_presets() -> list[str]:
    """The agent presets under ``conf/agent/``."""
    return sorted(p.stem for p in (Path(CONF_DIR) / "agent").glob("*.yaml"))


def _check_env(env, daqn: bool) -> None:
    """Refuse at build time what the agent cannot take, naming the requirement."""
    keys = set(env.observation_spec.keys())
    if daqn and (not {"abstract", "predicates"} <= keys or getattr(env, "abstraction", None) is None):
        raise UsageError(
            "make_agent: the env has no abstract state ('abstract'/'predicates' observations and "
            "env.abstraction); wrap it with daqn.envs.factory.wrap_with_abstraction(env, projection) "
            "(docs/tutorial.md, section 2)")
    if "observation" not in keys:
        raise UsageError(f"make_agent: the env has no 'observation' key (it has {sorted(map(str, keys))}); "
                         f"rename the observation with torchrl.envs.RenameTransform")
    obs = env.observation_spec["observation"]
    pixels = tuple(obs.shape[-2:]) == (84, 84)
    if (pixels and obs.dtype != torch.uint8) or not (obs.dtype in (torch.uint8, torch.bool) or obs.dtype.is_floating_point):
        raise UsageError(
            f"make_agent: the agent needs uint8 84x84 frames for its CNN (it scales them by 1/255), or "
            f"uint8 / bool / float vectors and planes for its MLP, but 'observation' is {obs.dtype} of shape "
            f"{tuple(obs.shape)}; convert it in the gymnasium env, e.g. a one-hot uint8 vector for a "
            f"discrete state (examples/train_my_env.py, OneHotCell)")
    from daqn.agents.common import action_spec

    action = action_spec(env)
    n = getattr(getattr(action, "space", None), "n", None)
    if n is None or action.dtype.is_floating_point or tuple(action.shape) != ():
        raise UsageError(
            f"make_agent: the agent needs one discrete action as an integer index (a Categorical spec of "
            f"shape []), got {type(action).__name__} of shape {tuple(action.shape)}; build the TorchRL env "
            f"with categorical_action_encoding=True")
    if int(n) > 256:
        raise UsageError(f"make_agent: the replay stores actions as uint8, so at most 256 actions; got {int(n)}")


def preset_config(preset: str = "daqn", env_name: str | None = None):
    """The whole config ``daqn-train agent=<preset>`` composes for an env named ``env_name``.

    Example:
        >>> preset_config("daqn", "montezuma").agent.network.head_capacity
        2000
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from daqn.config import register_configs

    presets = available_presets()
    if preset not in presets:
        raise UsageError(f"daqn.presets: unknown preset {preset!r}; available: {', '.join(presets)}")
    register_configs()
    name = OWN_ENV_NAME if env_name is None else str(env_name)
    hydra_now = GlobalHydra.instance()
    outer = hydra_now.hydra  # inside a Hydra app: compose in a context of our own, then restore the app's
    hydra_now.clear()
    try:
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose(config_name="config", overrides=[f"agent={preset}", f"env.name={name}"])
    finally:
        hydra_now.clear()
        if outer is not None:
            hydra_now.initialize(outer)


def make_agent(env, preset: str = "daqn", env_name: str | None = None, device: Any = "cpu", seed: int = 0,
               **overrides):
    """The agent of preset ``conf/agent/<preset>.yaml`` for ``env``, as daqn-train builds it.

    Args:
        env: a TorchRL env with the abstraction installed
            (:func:`daqn.envs.factory.wrap_with_abstraction`, or :func:`daqn.envs.make_env`).
        preset: an agent preset: ``daqn`` (the project's recipe), ``daqn_paper`` (the paper's
            constants), or the baselines ``ddqn`` / ``im``.
        env_name: the name the preset's ``${per_env:...}`` tables look up (``four_rooms``,
            ``toy_mr``, ``montezuma``, ``venture``); ``None``: an env of your own, every default.
        device: where the networks live (``"auto"``: cuda when available).
        seed: the planner's and replay's seed; torch's global generator (the networks' initial
            weights) is seeded with it too, as daqn-train does.
        **overrides: agent keys, dotted (``**{"planner.m": 10}``) or as a dict per node
            (``planner={"m": 10}``).

    Returns:
        the instantiated agent (``DAQNAgent`` for the DAQN presets): ``make_collector``,
        ``observe``, ``evaluate``, ``stats``, ``state_dict``.
    """
    from hydra.utils import instantiate
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from daqn.config import validate

    cfg = preset_config(preset, env_name)
    agent_cfg = cfg.agent
    for key, value in overrides.items():
        try:
            OmegaConf.update(agent_cfg, key, value, merge=True)
        except OmegaConfBaseException as err:
            raise ConfigError(f"make_agent: override {key}={value!r} refused ({type(err).__name__}: "
                              f"{str(err).splitlines()[0]}); agent keys: {', '.join(agent_cfg.keys())}") from err
    validate(cfg)
    is_daqn = str(agent_cfg.get("_target_", "")).endswith("DAQNAgent")
    _check_env(env, is_daqn)
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    torch.manual_seed(seed)
    return instantiate(agent_cfg, env=env, device=torch.device(device), seed=seed, _recursive_=False)
