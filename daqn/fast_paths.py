"""The only place where DAQN touches private TorchRL / tensordict / torch APIs, each with a public fallback.

Why: these shortcuts save per-step overhead, but private attributes change without notice. Each
function checks once, at import, that the private API is there and behaves as expected, and
otherwise takes its public fallback: an upgrade then costs speed, not correctness.

Force the fallbacks with ``DAQN_NO_FAST_PATHS=1`` (read at import) or ``fast_paths.ENABLED = False``.
Shortcuts that need public APIs only stay with their callers and honour ``ENABLED`` too
(``OptionReplayBuffer._draw``: the sampler and storage called without the buffer's locks).
"""
from __future__ import annotations

import os

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["ENABLED", "fast_set", "has_forward_hooks", "serial_env_members"]

#: False: every function here takes its public fallback
ENABLED: bool = os.environ.get("DAQN_NO_FAST_PATHS", "").strip().lower() in ("", "0", "false", "no")


def _probe_set_str() -> bool:
    """True when ``TensorDict._set_str(key, value, inplace=False, validated=True)`` stores ``value`` as is."""
    try:
        td, value = TensorDict(), torch.zeros(1)
        td._set_str("x", value, inplace=False, validated=True)
        td._set_str("x", value, inplace=False, validated=True)  # replacing an entry works too
        return td.get("x") is value and list(td.keys()) == ["x"]
    except Exception:  # noqa: BLE001 - any change of the private API means: use the fallback
        return False


def _probe_hooks() -> bool:
    """True when ``nn.Module`` keeps its forward (pre-)hooks in ``_forward_hooks`` / ``_forward_pre_hooks``."""
    try:
        m = torch.nn.Identity()
        if m._forward_hooks or m._forward_pre_hooks:
            return False
        handles = [m.register_forward_hook(lambda *a: None), m.register_forward_pre_hook(lambda *a: None)]
        seen = bool(m._forward_hooks) and bool(m._forward_pre_hooks)
        for h in handles:
            h.remove()
        module = torch.nn.modules.module  # global hooks (register_module_forward_hook) live here
        glob = isinstance(module._global_forward_hooks, dict) and isinstance(module._global_forward_pre_hooks, dict)
        return seen and glob and not (m._forward_hooks or m._forward_pre_hooks)
    except Exception:  # noqa: BLE001
        return False


_HAS_SET_STR = _probe_set_str()
_HAS_HOOK_DICTS = _probe_hooks()


def fast_set(td: TensorDictBase, key, value: torch.Tensor) -> None:
    """``td.set(key, value)`` without re-validating a tensor the caller built with the right shape and device.

    Why: validation is ~2/3 of a ``set`` and a grid-world step of the DAQN loop sets ~13 keys.
    Fallback: ``td.set``.
    """
    if ENABLED and _HAS_SET_STR and type(td) is TensorDict and isinstance(key, str):
        td._set_str(key, value, inplace=False, validated=True)
    else:
        td.set(key, value)


def has_forward_hooks(*modules: torch.nn.Module) -> bool:
    """Whether any of ``modules`` (or every module, globally) has forward (pre-)hooks; True when this cannot be told.

    Why: a direct path that bypasses modules' ``__call__`` is only equal to the general path
    without hooks, and torch has no public way to ask. Fallback: True (take the general path).
    """
    if not (ENABLED and _HAS_HOOK_DICTS):
        return True
    glob = torch.nn.modules.module
    if glob._global_forward_hooks or glob._global_forward_pre_hooks:
        return True
    return any(m._forward_hooks or m._forward_pre_hooks for m in modules)


def serial_env_members(env) -> list:
    """The member envs of an in-process ``SerialEnv`` (``[]`` for any other env).

    Why: the oracle L0 steps copies of the gymnasium grid envs behind a batched env, and
    ``SerialEnv`` has no public accessor for its members. Fallback: ``[]`` (a batched env is then
    refused with the oracle's own message).
    """
    from torchrl.envs import SerialEnv

    if not isinstance(env, SerialEnv):
        return []
    members = getattr(env, "_envs", None)
    return list(members) if isinstance(members, list) else []
