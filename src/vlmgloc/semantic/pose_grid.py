"""The pose grid of a semantic map: an (x, y) lattice over free space times evenly spaced headings.

Cell ``c`` is ``xy_index * heading_bins + heading_bin``; ``cell_of`` is pure index arithmetic through a
dense (rows, cols) table, so looking up thousands of particles costs a few array operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import SemanticMapError
from vlmgloc.maps import OccupancyMap

__all__ = ["PoseGrid"]


@dataclass(eq=False)
class PoseGrid:
    """A lattice of (x, y) points with a dense lookup table, times evenly spaced headings.

    Attributes:
        origin: world (x, y) of lattice point (col 0, row 0).
        spacing: metres between lattice points.
        heading_bins: headings per point; bin ``h`` is centred on ``h * 2 pi / heading_bins`` (wrapped).
        xy_index: (rows, cols) int32: the xy-cell index of each lattice point, -1 where there is no cell.
    """

    origin: tuple[float, float]
    spacing: float
    heading_bins: int
    xy_index: NDArray[np.int32]

    def __post_init__(self) -> None:
        self.origin = (float(self.origin[0]), float(self.origin[1]))
        self.spacing = float(self.spacing)
        self.heading_bins = int(self.heading_bins)
        self.xy_index = np.ascontiguousarray(self.xy_index, dtype=np.int32)
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise SemanticMapError(f"grid spacing must be positive, got {self.spacing}")
        if self.heading_bins < 1:
            raise SemanticMapError(f"heading_bins must be >= 1, got {self.heading_bins}")
        if self.xy_index.ndim != 2:
            raise SemanticMapError(f"xy_index must be a 2D table, got shape {self.xy_index.shape}")
        valid = self.xy_index[self.xy_index >= 0]
        if valid.size and not np.array_equal(np.sort(valid), np.arange(valid.size)):
            raise SemanticMapError("xy_index must number its cells 0..K-1 exactly once each")
        rows, cols = np.nonzero(self.xy_index >= 0)
        order = np.argsort(self.xy_index[rows, cols])
        self._rows, self._cols = rows[order], cols[order]

    @classmethod
    def over_free_space(
        cls, occupancy_map: OccupancyMap, spacing: float, heading_bins: int, clearance_m: float = 0.0
    ) -> PoseGrid:
        """Lattice points at ``spacing`` over the map's extent that fall in free cells (with clearance).

        The first point sits at the occupancy cell centre nearest to half a spacing in from the map's
        corner, so (for spacings that are multiples of the map resolution) every lattice point is a cell
        centre: never on a cell boundary, where a point's cell would be ambiguous.
        """
        h, w = occupancy_map.height, occupancy_map.width
        corners = occupancy_map.cell_to_world(
            np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        )
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        res = occupancy_map.resolution
        origin = lo + (math.floor(0.5 * spacing / res) + 0.5) * res
        n_cols = max(int(math.floor((hi[0] - origin[0]) / spacing)) + 1, 1)
        n_rows = max(int(math.floor((hi[1] - origin[1]) / spacing)) + 1, 1)
        gx, gy = np.meshgrid(origin[0] + spacing * np.arange(n_cols), origin[1] + spacing * np.arange(n_rows))
        xy = np.stack([gx, gy], axis=-1)
        keep = occupancy_map.is_free(xy)
        if clearance_m > 0.0:
            keep &= occupancy_map.distance_at(xy, outside=0.0) >= clearance_m
        xy_index = np.full((n_rows, n_cols), -1, dtype=np.int32)
        xy_index[keep] = np.arange(int(keep.sum()), dtype=np.int32)
        return cls((float(origin[0]), float(origin[1])), spacing, heading_bins, xy_index)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.xy_index.shape[0]), int(self.xy_index.shape[1])

    @property
    def n_xy(self) -> int:
        return int(self._rows.size)

    @property
    def n_cells(self) -> int:
        return self.n_xy * self.heading_bins

    @property
    def headings(self) -> NDArray[np.float64]:
        """(B,) heading-bin centres in [-pi, pi)."""
        theta = 2.0 * np.pi * np.arange(self.heading_bins) / self.heading_bins
        return (theta + np.pi) % (2.0 * np.pi) - np.pi

    @property
    def xy(self) -> NDArray[np.float64]:
        """(K, 2) world positions of the xy cells, in xy-index order."""
        return np.column_stack([self.origin[0] + self.spacing * self._cols, self.origin[1] + self.spacing * self._rows])

    @property
    def lattice_rc(self) -> NDArray[np.int64]:
        """(K, 2) (row, col) of each xy cell in the lattice."""
        return np.column_stack([self._rows, self._cols]).astype(np.int64)

    def poses(self) -> NDArray[np.float64]:
        """(M, 3) pose of every cell, cell ``c = xy * B + h``."""
        xy = np.repeat(self.xy, self.heading_bins, axis=0)
        theta = np.tile(self.headings, self.n_xy)
        return np.column_stack([xy, theta])

    def heading_bin(self, theta: ArrayLike) -> NDArray[np.int64]:
        """Nearest heading bin of angles (any range)."""
        step = 2.0 * np.pi / self.heading_bins
        return np.mod(np.rint(np.asarray(theta, dtype=np.float64) / step).astype(np.int64), self.heading_bins)

    def cell_of(self, poses: ArrayLike) -> NDArray[np.int64]:
        """(N,) cell of each pose (nearest lattice point + nearest heading bin), -1 off the grid."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise SemanticMapError(f"poses must be an (N, 3) array, got shape {poses.shape}")
        col = np.rint((poses[:, 0] - self.origin[0]) / self.spacing)
        row = np.rint((poses[:, 1] - self.origin[1]) / self.spacing)
        n_rows, n_cols = self.xy_index.shape
        inside = (col >= 0) & (col < n_cols) & (row >= 0) & (row < n_rows)  # NaN compares False
        col_i = np.where(inside, col, 0).astype(np.int64)
        row_i = np.where(inside, row, 0).astype(np.int64)
        xy = np.where(inside, self.xy_index[row_i, col_i], -1).astype(np.int64)
        theta = np.where(np.isfinite(poses[:, 2]), poses[:, 2], 0.0)
        return np.where(xy >= 0, xy * self.heading_bins + self.heading_bin(theta), -1)
