"""The one exception type for mistakes a user makes (a bad value, a busy or foreign run directory).

``daqn-train`` prints such an error as one line and exits 2; a traceback is shown only with
``HYDRA_FULL_ERROR=1``. Anything else is a bug and keeps its traceback.
"""
from __future__ import annotations


class UsageError(Exception):
    """A mistake in what was asked for, explained in its message."""


class ConfigError(UsageError, ValueError):
    """A config value outside its domain or choices, or a resume that would change the run."""


def choose(choices: dict, key: str, name: str):
    """``choices[name]`` (a preset's strategy by its name), or a ConfigError that names ``key``
    and the choices."""
    if name not in choices:
        raise ConfigError(f"{key}={name!r} is unknown; choose one of {', '.join(choices)}")
    return choices[name]
