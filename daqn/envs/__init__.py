"""Environments of daqn: the grid worlds (Four Rooms, Toy MR) and, elsewhere, Atari."""
from daqn.envs.factory import ENV_NAMES, make_env
from daqn.envs.gridworld import GridWorldEnv, MapFormatError

__all__ = ["ENV_NAMES", "GridWorldEnv", "MapFormatError", "make_env"]
