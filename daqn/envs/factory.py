"""make_env: a TorchRL env with the abstraction F and the option signal installed.

Grid worlds (``four_rooms``, ``toy_mr``) are built here; Atari games (``montezuma``,
``venture``) are delegated to :func:`daqn.envs.atari.make_atari_env`. Any other
gymnasium env can be given an abstraction with :func:`wrap_with_abstraction`.
"""
from __future__ import annotations

import functools
import importlib
import inspect
import math
import multiprocessing
import signal
from typing import Mapping

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, ParallelEnv, RenameTransform, SerialEnv, TransformedEnv
from torchrl.envs.gym_like import default_info_dict_reader

from daqn.abstraction.option_keys import OptionKeysTransform
from daqn.abstraction.option_signal import OptionSignalTransform
from daqn.abstraction.transform import AbstractStateTransform
from daqn.envs.repeat_guard import RepeatGuard
from daqn.fast_paths import fast_set

__all__ = ["make_env", "wrap_with_abstraction", "resolve_projection", "ENV_NAMES"]

GRID_IDS = {"four_rooms": "daqn/FourRooms-v0", "toy_mr": "daqn/ToyMR-v0"}
ATARI_GAMES = ("montezuma", "venture")
ENV_NAMES = tuple(GRID_IDS) + ATARI_GAMES
#: grid-world keyword arguments forwarded to ``gymnasium.make`` (``None`` = env default; for
#: ``max_steps``, no limit)
GRID_KWARGS = ("map_file", "sector_file", "obs_mode", "lives", "max_steps", "repeat_action_probability")


class TrueStateInfoReader(default_info_dict_reader):
    """``default_info_dict_reader`` for true-state keys: accepts python ints/bools in ``info``.

    Why not the parent's ``__call__``: it runs ``TensorDict.set`` with full validation per key,
    ~40% of a grid-world step. Here each value is cast once to its spec's dtype and shape (a
    wrong size still raises ``ValueError`` naming the key) and set without re-validation.
    A key missing from ``info`` is filled with the spec's zero, as in the parent.
    """

    def __init__(self, keys, spec):
        super().__init__(keys, spec=spec)
        self._layout = {key: (self.info_spec[key].dtype, tuple(self.info_spec[key].shape)) for key in self.keys}

    def __call__(self, info_dict, tensordict):
        device = tensordict.device
        if (not isinstance(info_dict, Mapping) or type(tensordict) is not TensorDict or tensordict.batch_size
                or (device is not None and device.type != "cpu")):
            if isinstance(info_dict, Mapping):
                info_dict = {k: np.array(v) for k, v in info_dict.items() if k in self._layout}
            return super().__call__(info_dict, tensordict)
        for key, (dtype, shape) in self._layout.items():
            value = info_dict.get(key)
            if value is None:
                tensor = self.info_spec[key].zero()
            else:
                # copy arrays: an env may hand out cached arrays, and tensors share numpy memory
                tensor = torch.tensor(value, dtype=dtype)
                if tensor.shape != shape:
                    if tensor.numel() != math.prod(shape):
                        raise ValueError(
                            f"TrueStateInfoReader: info[{key!r}] has shape {tuple(tensor.shape)}, "
                            f"its spec expects {shape}"
                        )
                    tensor = tensor.reshape(shape)
            fast_set(tensordict, key, tensor)
        return tensordict


def _import(path: str):
    module, _, attr = path.rpartition(".")
    if not module:
        raise ValueError(f"abstraction {path!r} must be a dotted path 'package.module.ClassName'")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"abstraction {path!r} could not be imported: {err}") from err


def _takes_env(factory) -> bool:
    """True when the factory's first parameter is required or named ``env``."""
    try:
        params = list(inspect.signature(factory).parameters.values())
    except (TypeError, ValueError):
        return True
    if not params or params[0].kind not in (params[0].POSITIONAL_ONLY, params[0].POSITIONAL_OR_KEYWORD):
        return False
    return params[0].default is params[0].empty or params[0].name == "env"


def resolve_projection(abstraction, env=None, default=None):
    """Turn ``abstraction`` into a projection instance.

    Args:
        abstraction: ``None`` (use ``default``), a projection instance, a class or
            factory, a dotted path string (``"my_pkg.MyProjection"``), or a mapping with
            ``_target_`` (a Hydra node; other entries become keyword arguments).
            A class/factory/path is called as ``factory(env, **kwargs)`` when its first
            parameter has no default or is named ``env``, else as ``factory(**kwargs)``.
        env: the unwrapped gymnasium env handed to the factory.
        default: factory used when ``abstraction`` is ``None``.
    """
    kwargs = {}
    if abstraction is None:
        abstraction = default
    if isinstance(abstraction, Mapping) or (hasattr(abstraction, "keys") and hasattr(abstraction, "get")
                                            and not hasattr(abstraction, "project")):
        cfg = dict(abstraction)
        if "_target_" not in cfg:
            raise ValueError(f"abstraction mapping needs a '_target_' entry, got keys {sorted(cfg)}")
        abstraction = cfg.pop("_target_")
        kwargs = {k: v for k, v in cfg.items() if not k.startswith("_")}
    if isinstance(abstraction, str):
        abstraction = _import(abstraction)
    if abstraction is None:
        raise ValueError("no abstraction given and no default for this env")
    if not hasattr(abstraction, "project") or isinstance(abstraction, type):
        if not callable(abstraction):
            raise TypeError(f"abstraction must be a Projection, class, factory or dotted path, got {abstraction!r}")
        takes_env = _takes_env(abstraction) and env is not None
        abstraction = abstraction(env, **kwargs) if takes_env else abstraction(**kwargs)
    for attr in ("spec", "info_keys", "project"):
        if not hasattr(abstraction, attr):
            raise TypeError(f"abstraction {abstraction!r} is not a projection: it has no {attr!r}")
    return abstraction


def wrap_with_abstraction(env: EnvBase, projection, step_cap: int = 500, extra_info_keys=None,
                          lives_key=None, life_lost_key=None) -> TransformedEnv:
    """Install the projection's info reader on a ``GymEnv`` and append the three transforms.

    They are :class:`AbstractStateTransform`, :class:`OptionSignalTransform` and
    :class:`~daqn.abstraction.option_keys.OptionKeysTransform` (the planner's option keys as
    declared env state, with the option step count and summed env reward).

    Args:
        env: a TorchRL gym env (``GymEnv``/``GymWrapper``) or any env already providing
            ``projection.info_keys``.
        projection: the projection F.
        step_cap: option step budget for :class:`OptionSignalTransform`.
        extra_info_keys: more ``{info_key: TensorSpec}`` to read (e.g. ``lives``).
        lives_key, life_lost_key: forwarded to :class:`OptionSignalTransform`.

    Returns:
        a ``TransformedEnv`` exposing ``env.projection`` and ``env.abstraction`` (the spec).
    """
    keys = {**dict(projection.info_keys), **dict(extra_info_keys or {})}
    if hasattr(env, "set_info_dict_reader") and keys:
        env.set_info_dict_reader(TrueStateInfoReader(list(keys), spec=keys))
    out = TransformedEnv(env)
    obs_keys = set(out.observation_spec.keys())
    if "pixels" in obs_keys and "observation" not in obs_keys:
        out.append_transform(RenameTransform(["pixels"], ["observation"]))
    out.append_transform(AbstractStateTransform(projection))
    out.append_transform(OptionSignalTransform(step_cap=step_cap, lives_key=lives_key, life_lost_key=life_lost_key))
    # the planner's option keys as declared env state (stock collectors, ParallelEnv workers)
    out.append_transform(OptionKeysTransform(projection.spec.num_attributes, projection.spec.num_predicates))
    out.projection = projection
    out.abstraction = projection.spec
    return out


def _grid_env(name, seed=None, device=None, step_cap=500, abstraction=None, use_sectors=None,
              categorical_action_encoding=True, **env_kwargs):
    import gymnasium as gym
    from torchrl.envs import GymEnv

    env_id = GRID_IDS[name]
    if env_id not in gym.registry:
        importlib.import_module("daqn.envs.gridworld")
    if env_id not in gym.registry:
        importlib.import_module("daqn.envs.gridworld.env")
    env_kwargs.setdefault("obs_mode", "grid")
    # None means "the env's default", except max_steps=None: no step limit (the paper's Toy MR)
    kwargs = {k: v for k, v in env_kwargs.items() if v is not None or k == "max_steps"}
    base = GymEnv(env_id, device=device, categorical_action_encoding=categorical_action_encoding, **kwargs)
    from daqn.abstraction.gridworld import GridWorldProjection

    default = functools.partial(GridWorldProjection, use_sectors=use_sectors)
    # GymEnv forwards unknown attributes to the gym env it wraps (documented on TorchRL's _EnvWrapper)
    projection = resolve_projection(abstraction, base.unwrapped, default=default)
    extra = {} if "lives" in projection.info_keys else {"lives": Unbounded((), dtype=torch.int64)}
    env = wrap_with_abstraction(base, projection, step_cap=step_cap, extra_info_keys=extra, lives_key="lives")
    # a deterministic grid: the action mask of agent.acting=no_repeat (daqn/envs/repeat_guard.py)
    env.append_transform(RepeatGuard(int(env.action_spec.space.n)))
    if seed is not None:
        env.set_seed(seed)
    return env


def make_env(name: str, num_envs: int | None = None, parallel: bool = False, **overrides) -> EnvBase:
    """Build a DAQN environment by name.

    Args:
        name: one of ``four_rooms``, ``toy_mr`` (grid worlds), ``montezuma``, ``venture`` (Atari).
        num_envs: if given, a batched ``SerialEnv``/``ParallelEnv`` of that many copies, each
            worker holding its own transforms.
        parallel: use ``ParallelEnv`` (worker processes) instead of ``SerialEnv``.
        **overrides: grid worlds accept ``map_file``, ``sector_file``, ``obs_mode`` ("grid"),
            ``lives``, ``max_steps`` (``None``: no limit), ``repeat_action_probability`` (to
            ``gymnasium.make``), and
            ``seed``, ``device``, ``step_cap`` (500), ``abstraction`` (projection instance,
            class, dotted path or Hydra node), ``use_sectors``, ``categorical_action_encoding``.
            Atari names forward everything to ``daqn.envs.atari.make_atari_env``.

    Returns:
        a ``TransformedEnv`` (or batched env) with ``env.abstraction`` (the
        :class:`AbstractionSpec`) and ``env.projection``.

    Example:
        >>> env = make_env("toy_mr", seed=0, step_cap=100)
        >>> env.abstraction.attributes[:2]
        ['room', 'sector']
        >>> env.rollout(5)["next", "abstract"].shape[-1] == env.abstraction.num_attributes
        True
    """
    if name not in ENV_NAMES:
        raise ValueError(f"make_env: unknown env {name!r}; available: {', '.join(ENV_NAMES)}")
    if num_envs is not None:
        return _batched(name, int(num_envs), parallel, overrides)
    if name in GRID_IDS:
        return _grid_env(name, **overrides)
    from daqn.envs.atari import make_atari_env

    if overrides.get("abstraction") is not None:  # Atari factories are called without an env
        overrides["abstraction"] = resolve_projection(overrides["abstraction"])
    return make_atari_env(name, **overrides)


def _build_in_worker(create):
    """Build a ParallelEnv worker's env, the worker deaf to Ctrl-C.

    Ctrl-C in a terminal signals the whole process group: a worker killed by it would leave the
    main process unable to finish its batch and write the last checkpoint. The main process
    (``daqn.checkpoint.StopRequest``) stops the run and then closes its workers. TorchRL also
    calls this in the main process (to read the specs), which must keep hearing Ctrl-C.
    """
    if multiprocessing.parent_process() is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return create()


def _batched(name, num_envs, parallel, overrides):
    if num_envs < 1:
        raise ValueError(f"make_env: num_envs must be >= 1, got {num_envs}")
    seed = overrides.pop("seed", None)
    device = overrides.get("device")
    create = functools.partial(make_env, name, **overrides)
    probe = create()  # read the projection once in this process
    if parallel:
        # daemon workers end with the main process, even when it is stopped by force
        env = ParallelEnv(num_envs, functools.partial(_build_in_worker, create), device=device, daemon=True)
    else:
        env = SerialEnv(num_envs, create, device=device)
    if seed is not None:
        env.set_seed(seed)
    env.projection, env.abstraction = probe.projection, probe.abstraction
    probe.close()
    return env
