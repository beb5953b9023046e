"""Environments of daqn: the grid worlds (Four Rooms, Toy MR) and, elsewhere, Atari."""
from daqn.envs.gridworld import GridWorldEnv, MapFormatError

__all__ = ["GridWorldEnv", "MapFormatError"]
# make_env: see factory.py
