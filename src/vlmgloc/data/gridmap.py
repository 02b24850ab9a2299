"""Old home of :mod:`vlmgloc.maps.gridmap` (log-odds grid mapping), kept so that existing imports work."""

from vlmgloc.maps.gridmap import GridMappingConfig, LogOddsGrid, build_occupancy_map, map_bounds, scan_endpoints

__all__ = ["GridMappingConfig", "LogOddsGrid", "build_occupancy_map", "scan_endpoints", "map_bounds"]
