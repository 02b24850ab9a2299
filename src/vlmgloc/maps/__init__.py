"""Occupancy maps: ROS map_server I/O, conversions, distance field, vectorized raycasting."""

from vlmgloc.maps.io import load_map, save_map
from vlmgloc.maps.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap

__all__ = ["OccupancyMap", "load_map", "save_map", "FREE", "OCCUPIED", "UNKNOWN"]
