"""Deep Abstract Q-Networks (DAQN) as TorchRL modular components.

Importing the package registers the grid worlds with gymnasium:
``gym.make("daqn/FourRooms-v0", **kwargs)`` and ``gym.make("daqn/ToyMR-v0", **kwargs)``, where
kwargs are those of :class:`daqn.envs.gridworld.env.GridWorldEnv`.
"""
from pathlib import Path as _Path

__version__ = "0.1.0"


def _register_gridworlds() -> None:
    import gymnasium as gym

    maps = _Path(__file__).resolve().parent / "envs" / "maps"
    specs = {
        "daqn/FourRooms-v0": ("daqn.envs.gridworld.env:GridWorldEnv",
                              {"map_file": str(maps / "four_rooms.txt"), "sector_file": None}),
        # a map_file of your own is paired with its own <stem>_abs.txt, or none
        "daqn/ToyMR-v0": ("daqn.envs.gridworld.env:make_toy_mr", {}),
    }
    for env_id, (entry_point, kwargs) in specs.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, kwargs=kwargs)


_register_gridworlds()
