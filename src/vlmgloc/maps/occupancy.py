"""The occupancy grid map: cells, world <-> cell conversions, masks, distance field, raycasting.

Cell values follow ROS ``nav_msgs/OccupancyGrid``: ``0`` free, ``100`` occupied, ``-1`` unknown
(``scale`` mode maps may hold values in between). The grid is stored with row 0 at the *bottom*
(lowest world y), the way OccupancyGrid data is laid out; image files have row 0 at the top and are
flipped on load and save (``vlmgloc.maps.io``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from vlmgloc.errors import MapError
from vlmgloc.maps.raycast import cast_rays

__all__ = ["OccupancyMap", "FREE", "OCCUPIED", "UNKNOWN", "OCCUPIED_VALUE_THRESHOLD"]

FREE = 0
OCCUPIED = 100
UNKNOWN = -1
OCCUPIED_VALUE_THRESHOLD = 50
"""Cells with value >= this are occupied, 0 <= value < this are free (only matters for ``scale`` maps)."""


@dataclass(eq=False)
class OccupancyMap:
    """A 2D occupancy grid in the map frame.

    Attributes:
        grid: (H, W) int8 values (0 free, 100 occupied, -1 unknown), row 0 = lowest y.
        resolution: metres per cell.
        origin: (x, y, yaw) of the lower-left corner of cell (0, 0) in the map frame.
        source: the file it came from, if any (used in error messages).
    """

    grid: NDArray[np.int8]
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str | None = field(default=None)

    def __post_init__(self) -> None:
        grid = np.asarray(self.grid)
        if grid.ndim != 2 or grid.size == 0:
            raise MapError(f"occupancy grid must be a non-empty 2D array, got shape {grid.shape}", path=self.source)
        if not np.isfinite(self.resolution) or self.resolution <= 0:
            raise MapError(f"resolution must be a positive number, got {self.resolution}", path=self.source)
        self.grid = np.ascontiguousarray(grid, dtype=np.int8)
        self.resolution = float(self.resolution)
        if len(self.origin) != 3:
            raise MapError(f"origin must be (x, y, yaw), got {self.origin!r}", path=self.source)
        x, y, yaw = (float(v) for v in self.origin)
        self.origin = (x, y, yaw)

    @classmethod
    def from_array(
        cls, grid: ArrayLike, resolution: float, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> OccupancyMap:
        """A map from an array laid out with row 0 at the lowest y (``grid[row, col]``)."""
        return cls(np.asarray(grid, dtype=np.int8), resolution, origin)

    # ----------------------------------------------------------------- shape and masks
    @property
    def height(self) -> int:
        return int(self.grid.shape[0])

    @property
    def width(self) -> int:
        return int(self.grid.shape[1])

    @property
    def size_m(self) -> tuple[float, float]:
        """Map extent (width, height) in metres."""
        return self.width * self.resolution, self.height * self.resolution

    @cached_property
    def occupied_mask(self) -> NDArray[np.bool_]:
        return self.grid >= OCCUPIED_VALUE_THRESHOLD

    @cached_property
    def free_mask(self) -> NDArray[np.bool_]:
        return (self.grid >= 0) & (self.grid < OCCUPIED_VALUE_THRESHOLD)

    @cached_property
    def unknown_mask(self) -> NDArray[np.bool_]:
        return self.grid < 0

    @cached_property
    def free_area_m2(self) -> float:
        return float(self.free_mask.sum()) * self.resolution**2

    # ----------------------------------------------------------------- conversions
    def world_to_grid(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Continuous grid coordinates (col, row) of world points ``(..., 2)``."""
        xy = np.asarray(xy, dtype=np.float64)
        ox, oy, yaw = self.origin
        dx, dy = xy[..., 0] - ox, xy[..., 1] - oy
        if yaw != 0.0:
            c, s = np.cos(yaw), np.sin(yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        return np.stack([dx / self.resolution, dy / self.resolution], axis=-1)

    def world_to_cell(self, xy: ArrayLike) -> NDArray[np.int64]:
        """Integer cell indices (col, row) of world points ``(..., 2)`` (may be out of bounds)."""
        return np.floor(self.world_to_grid(xy)).astype(np.int64)

    def cell_to_world(self, cells: ArrayLike) -> NDArray[np.float64]:
        """World coordinates of the centres of cells ``(..., 2)`` given as (col, row)."""
        cells = np.asarray(cells, dtype=np.float64)
        gx = (cells[..., 0] + 0.5) * self.resolution
        gy = (cells[..., 1] + 0.5) * self.resolution
        ox, oy, yaw = self.origin
        if yaw != 0.0:
            c, s = np.cos(yaw), np.sin(yaw)
            gx, gy = c * gx - s * gy, s * gx + c * gy
        return np.stack([gx + ox, gy + oy], axis=-1)

    def in_bounds(self, cells: ArrayLike) -> NDArray[np.bool_]:
        cells = np.asarray(cells)
        return (
            (cells[..., 0] >= 0) & (cells[..., 0] < self.width) & (cells[..., 1] >= 0) & (cells[..., 1] < self.height)
        )

    def _lookup(self, values: np.ndarray, xy: ArrayLike, outside: float | bool) -> np.ndarray:
        cells = self.world_to_cell(xy)
        inside = self.in_bounds(cells)
        col = np.clip(cells[..., 0], 0, self.width - 1)
        row = np.clip(cells[..., 1], 0, self.height - 1)
        return np.where(inside, values[row, col], outside)

    def is_free(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """True where world points fall in free cells (False off the map)."""
        return self._lookup(self.free_mask, xy, False).astype(bool)

    def is_occupied(self, xy: ArrayLike) -> NDArray[np.bool_]:
        return self._lookup(self.occupied_mask, xy, False).astype(bool)

    # ----------------------------------------------------------------- distance field
    @cached_property
    def distance_field(self) -> NDArray[np.float32]:
        """(H, W) metres from each cell centre to the nearest occupied cell centre.

        With no occupied cell at all, every value is +inf.
        """
        if not self.occupied_mask.any():
            return np.full(self.grid.shape, np.inf, dtype=np.float32)
        dist = ndimage.distance_transform_edt(~self.occupied_mask)
        return (dist * self.resolution).astype(np.float32)

    @cached_property
    def surface_distance_field(self) -> NDArray[np.float32]:
        """(H, W) metres from each cell centre to the nearest obstacle *surface*.

        Outside obstacles it is :attr:`distance_field`; inside an occupied region it is the depth below
        the region's boundary layer (0 in the occupied cells next to non-occupied ones), so a point
        pushed into a thick obstacle is as far from the surface as one left short of it.
        """
        outside = self.distance_field
        if not self.occupied_mask.any() or self.occupied_mask.all():
            return outside
        depth = np.maximum(ndimage.distance_transform_edt(self.occupied_mask) - 1.0, 0.0) * self.resolution
        return np.where(self.occupied_mask, depth, outside).astype(np.float32)

    def distance_at(self, xy: ArrayLike, outside: float = np.inf) -> NDArray[np.float64]:
        """Distance field at world points ``(..., 2)``; ``outside`` off the map."""
        return self._lookup(self.distance_field, xy, outside).astype(np.float64)

    # ----------------------------------------------------------------- raycasting
    def _safe_cells(self, unknown_blocks: bool) -> np.ndarray:
        """Distance in cells to the nearest ray-blocking cell (0 at blocking cells), cached."""
        key = "_safe_unknown" if unknown_blocks else "_safe_occupied"
        cached = self.__dict__.get(key)
        if cached is None:
            blocking = self.occupied_mask | self.unknown_mask if unknown_blocks else self.occupied_mask
            if blocking.any():
                cached = ndimage.distance_transform_edt(~blocking).astype(np.float32)
            else:
                cached = np.full(blocking.shape, 1e9, dtype=np.float32)
            self.__dict__[key] = cached
        return cached

    def raycast(
        self,
        poses: ArrayLike,
        bearings: ArrayLike,
        max_range: float,
        unknown_blocks: bool = False,
    ) -> NDArray[np.float64]:
        """Range to the first blocking cell for many rays from many poses in one call.

        Args:
            poses: (P, 3) ray origins ``[x, y, theta]`` in the map frame (or a single (3,) pose).
            bearings: (B,) angles relative to each pose's heading, shared by all poses, or (P, B).
            max_range: rays longer than this return ``max_range`` (no hit); a ray leaving the map
                is a no-hit too.
            unknown_blocks: whether unknown cells stop rays (as the outside of a building does).

        Returns:
            (P, B) ranges in metres (or (B,) for a single pose).
        """
        poses = np.asarray(poses, dtype=np.float64)
        single = poses.ndim == 1
        poses = np.atleast_2d(poses)
        bearings = np.asarray(bearings, dtype=np.float64)
        if bearings.ndim == 1:
            bearings = bearings[None, :]
        grid_xy = self.world_to_grid(poses[:, :2])
        angles = poses[:, 2:3] + bearings - self.origin[2]
        safe = self._safe_cells(unknown_blocks)
        cells = cast_rays(safe, grid_xy[:, 0:1], grid_xy[:, 1:2], angles, max_range / self.resolution)
        ranges = np.minimum(cells * self.resolution, max_range)
        return ranges[0] if single else ranges

    # ----------------------------------------------------------------- sampling, identity
    @cached_property
    def free_cells(self) -> NDArray[np.int64]:
        """(F, 2) (col, row) of every free cell."""
        rows, cols = np.nonzero(self.free_mask)
        return np.stack([cols, rows], axis=-1).astype(np.int64)

    def sample_free(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``n`` poses uniform over free space (uniform within each cell, uniform heading)."""
        cells = self.free_cells
        if len(cells) == 0:
            raise MapError("the map has no free cells to sample from", path=self.source)
        pick = cells[rng.integers(0, len(cells), size=n)]
        jitter = rng.random((n, 2)) - 0.5
        xy = self.cell_to_world(pick + jitter)
        theta = rng.uniform(-np.pi, np.pi, size=n)
        return np.column_stack([xy, theta])

    @cached_property
    def content_hash(self) -> str:
        """A short hash of the grid, resolution and origin: identifies the map a product was built for."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.grid).tobytes())
        h.update(np.asarray([self.resolution, *self.origin, *self.grid.shape], dtype=np.float64).tobytes())
        return h.hexdigest()[:16]
