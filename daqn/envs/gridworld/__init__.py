"""Grid-world engine of Four Rooms and Toy Montezuma's Revenge (map parser, env, frames)."""
from daqn.envs.gridworld.env import MAPS_DIR, GridState, GridWorldEnv, default_map
from daqn.envs.gridworld.maps import MapFormatError, parse_map, parse_sectors

__all__ = ["GridWorldEnv", "GridState", "MapFormatError", "parse_map", "parse_sectors", "default_map", "MAPS_DIR"]
