"""The simulated world: structure grid, objects with attributes, and a waypoint graph of the free space.

A :class:`World` is pure data. Its published occupancy map (what a SLAM run would have built) is
the structure plus the footprints of objects that a planar lidar sees; after a month-later change
the *true* occupancy (used to raycast scans) differs from the published one, as in real life.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.jsonio import dumps_json
from vlmgloc.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap

__all__ = ["WorldObject", "World", "GridCanvas", "footprint_cells"]


@dataclass
class WorldObject:
    """One thing in the world.

    Attributes:
        id: unique id (``chair_012``, ``p0451``).
        cls: object class (``chair``, ``monitor``, ``product``...).
        x, y: position in the map frame (for a surface object: the point on the surface).
        perm: permanence class ``S`` (structure), ``QS`` (movable furniture/equipment), ``D`` (transient).
        z: vertical extent (bottom, top) in metres above the floor.
        width_m: horizontal extent across the line of sight (or along the surface).
        normal: direction the surface faces (radians), or None for free-standing objects seen from all sides.
        attributes: canonical attributes the simulated VLM phrases from (noun, colour, material,
            features, text, state; for products product_name, brand, category, base, size).
        footprint: (length, depth, yaw) of a rectangle centred on (x, y) that a planar lidar sees, or None.
        slack_m: a sight line may hit an occupied cell this close before the object and still see it
            (a monitor standing on a desk, a product on its shelf).
        description: the canonical description (ground truth only; the VLM never copies it).
    """

    id: str
    cls: str
    x: float
    y: float
    perm: str
    z: tuple[float, float]
    width_m: float
    normal: float | None = None
    attributes: dict[str, Any] = field(default_factory=dict)
    footprint: tuple[float, float, float] | None = None
    slack_m: float = 0.0
    description: str = ""

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> WorldObject:
        """Inverse of :meth:`to_json`."""
        values = dict(data)
        values["z"] = tuple(values["z"])
        if values.get("footprint") is not None:
            values["footprint"] = tuple(values["footprint"])
        return cls(**values)

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["z"] = [round(v, 3) for v in self.z]
        data["x"], data["y"] = round(self.x, 3), round(self.y, 3)
        if self.normal is not None:
            data["normal"] = round(self.normal, 4)
        if self.footprint is not None:
            data["footprint"] = [round(v, 3) for v in self.footprint]
        return data


class GridCanvas:
    """A grid being drawn in world coordinates (metres); row 0 is the lowest y."""

    def __init__(self, width_m: float, height_m: float, resolution: float = 0.05, margin_m: float = 0.5):
        self.resolution = resolution
        self.origin = (-margin_m, -margin_m, 0.0)
        cols = int(math.ceil((width_m + 2 * margin_m) / resolution))
        rows = int(math.ceil((height_m + 2 * margin_m) / resolution))
        self.grid = np.full((rows, cols), UNKNOWN, dtype=np.int8)

    def _span(self, lo: float, hi: float, origin: float, limit: int) -> slice:
        a = int(round((lo - origin) / self.resolution))
        b = int(round((hi - origin) / self.resolution))
        return slice(max(0, min(a, b)), min(limit, max(a, b)))

    def rect(self, x0: float, y0: float, x1: float, y1: float, value: int) -> None:
        """Fill the axis-aligned rectangle [x0, x1] x [y0, y1] (cell edges snapped to the grid)."""
        rows = self._span(y0, y1, self.origin[1], self.grid.shape[0])
        cols = self._span(x0, x1, self.origin[0], self.grid.shape[1])
        self.grid[rows, cols] = value

    def free(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.rect(x0, y0, x1, y1, FREE)

    def wall(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.rect(x0, y0, x1, y1, OCCUPIED)


def footprint_cells(
    occ_shape: tuple[int, int], resolution: float, origin: tuple[float, float, float], obj: WorldObject
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(rows, cols) of the cells whose centres fall inside an object's footprint rectangle."""
    assert obj.footprint is not None
    length, depth, yaw = obj.footprint
    radius = 0.5 * math.hypot(length, depth)
    c0 = int(math.floor((obj.x - radius - origin[0]) / resolution))
    c1 = int(math.ceil((obj.x + radius - origin[0]) / resolution))
    r0 = int(math.floor((obj.y - radius - origin[1]) / resolution))
    r1 = int(math.ceil((obj.y + radius - origin[1]) / resolution))
    c0, r0 = max(c0, 0), max(r0, 0)
    c1, r1 = min(c1, occ_shape[1]), min(r1, occ_shape[0])
    if c1 <= c0 or r1 <= r0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cols, rows = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    cx = origin[0] + (cols + 0.5) * resolution - obj.x
    cy = origin[1] + (rows + 0.5) * resolution - obj.y
    c, s = math.cos(yaw), math.sin(yaw)
    along = c * cx + s * cy
    across = -s * cx + c * cy
    inside = (np.abs(along) <= 0.5 * length) & (np.abs(across) <= 0.5 * depth)
    return rows[inside].astype(np.int64), cols[inside].astype(np.int64)


@dataclass
class World:
    """A procedural world: structure, objects and the waypoint graph routes are planned on.

    Attributes:
        domain: ``lab`` or ``grocery``.
        structure: (H, W) int8 grid of walls, shelves and fixed furniture (row 0 = lowest y).
        resolution, origin: grid geometry (``OccupancyMap`` conventions).
        objects: every non-transient object.
        nodes: (N, 2) waypoint positions in free space.
        edges: undirected waypoint pairs whose straight segment is free.
        look_nodes: waypoints where a mapping run turns to look around.
        size_m: building (width, height).
        regions: named rectangles (aisles, rooms, cubicles) for pictures and debugging.
    """

    domain: str
    structure: NDArray[np.int8]
    resolution: float
    origin: tuple[float, float, float]
    objects: list[WorldObject]
    nodes: NDArray[np.float64]
    edges: list[tuple[int, int]]
    look_nodes: list[int]
    size_m: tuple[float, float]
    regions: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)

    def occupancy(self, extra_objects: list[WorldObject] | None = None) -> OccupancyMap:
        """The structure plus every footprint (this world's objects and ``extra_objects``)."""
        grid = self.structure.copy()
        for obj in [*self.objects, *(extra_objects or [])]:
            if obj.footprint is None:
                continue
            rows, cols = footprint_cells(grid.shape, self.resolution, self.origin, obj)
            grid[rows, cols] = OCCUPIED
        return OccupancyMap(grid, self.resolution, self.origin)

    def structure_map(self) -> OccupancyMap:
        return OccupancyMap(self.structure.copy(), self.resolution, self.origin)

    def copy(self) -> World:
        return copy.deepcopy(self)

    def by_id(self) -> dict[str, WorldObject]:
        return {o.id: o for o in self.objects}

    def to_json(self) -> dict[str, Any]:
        """Ground truth for debugging and tests (a localizer must never read it)."""
        return {
            "domain": self.domain,
            "size_m": list(self.size_m),
            "resolution": self.resolution,
            "origin": list(self.origin),
            "nodes": np.round(self.nodes, 3).tolist(),
            "edges": [list(e) for e in self.edges],
            "look_nodes": list(self.look_nodes),
            "regions": {k: [round(v, 3) for v in r] for k, r in self.regions.items()},
            "objects": [o.to_json() for o in self.objects],
        }

    def save_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dumps_json(self.to_json(), ensure_ascii=True))
        return path
