"""Deep Abstract Q-Networks (DAQN) as TorchRL modular components.

Importing the package registers the grid worlds with gymnasium:
``gym.make("daqn/FourRooms-v0", **kwargs)`` and ``gym.make("daqn/ToyMR-v0", **kwargs)``, where
kwargs are those of :class:`daqn.envs.gridworld.env.GridWorldEnv`. The env comes in a
``TimeLimit`` at its ``max_steps`` (default 10,000: ``env.spec.max_episode_steps``; ``None``: no limit).
"""
from pathlib import Path as _Path

__version__ = "0.1.0"


def _register_gridworlds() -> None:
    import gymnasium as gym

    maps = _Path(__file__).resolve().parent / "envs" / "maps"
    # the entry points wrap the env in a TimeLimit at its own max_steps (10,000 unless given;
    # None: no limit), see daqn/envs/gridworld/registration.py; no max_episode_steps here, which
    # gym.make would stack on top of any max_steps asked for
    specs = {
        "daqn/FourRooms-v0": ("daqn.envs.gridworld.registration:make_four_rooms_env",
                              {"map_file": str(maps / "four_rooms.txt"), "sector_file": None}),
        # a map_file of your own is paired with its own <stem>_abs.txt, or none
        "daqn/ToyMR-v0": ("daqn.envs.gridworld.registration:make_toy_mr_env", {}),
    }
    for env_id, (entry_point, kwargs) in specs.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, kwargs=kwargs)


_register_gridworlds()


def __getattr__(name: str):
    """``daqn.make_agent``, imported on first use: ``import daqn`` stays light (no Hydra, no TorchRL)."""
    if name == "make_agent":
        from daqn.presets import make_agent

        return make_agent
    raise AttributeError(f"module 'daqn' has no attribute {name!r}")
