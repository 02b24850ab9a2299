"""Which landmarks each pose cell's camera sees: range, field of view, and occlusion by the map.

Occlusion does not depend on heading, so one ray is cast per (lattice point, landmark in range) pair,
all in one vectorized raycast call. A landmark counts as unoccluded when the ray reaches to within
``tolerance_m`` of it: landmarks are fused from depth readings, so they sit on the faces of shelves,
desks and walls (or a few centimetres inside them), and their own surface must not hide them.
The field-of-view test then expands each unoccluded pair to the heading bins whose camera cone holds
it: a contiguous run of bins, computed arithmetically (no per-heading loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vlmgloc.maps import OccupancyMap

__all__ = ["VisibilityTable", "default_tolerance", "unoccluded_pairs", "visible_landmarks"]


@dataclass
class VisibilityTable:
    """Visible (cell, landmark) entries, sorted by cell then distance.

    Attributes:
        cell: (P,) pose cell ``xy * heading_bins + heading_bin``.
        landmark: (P,) landmark index.
        distance: (P,) metres from the cell to the landmark.
        bearing: (P,) landmark bearing relative to the cell heading (radians, counter-clockwise positive).
    """

    cell: NDArray[np.int64]
    landmark: NDArray[np.int64]
    distance: NDArray[np.float64]
    bearing: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.cell.shape[0])

    def of_cell(self, cell: int) -> NDArray[np.int64]:
        """Landmarks visible from one cell, nearest first."""
        lo, hi = np.searchsorted(self.cell, [cell, cell + 1])
        return self.landmark[lo:hi]


def default_tolerance(occupancy_map: OccupancyMap) -> float:
    """0.3 m or two map cells, whichever is larger."""
    return max(0.3, 2.0 * occupancy_map.resolution)


def unoccluded_pairs(
    xy: NDArray[np.floating],
    landmarks_xy: NDArray[np.floating],
    occupancy_map: OccupancyMap,
    max_range_m: float,
    tolerance_m: float | None = None,
    unknown_blocks: bool = False,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """(point, landmark, distance, world angle) of every pair within range with a clear line of sight."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    landmarks_xy = np.asarray(landmarks_xy, dtype=np.float64).reshape(-1, 2)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    if xy.shape[0] == 0 or landmarks_xy.shape[0] == 0:
        return empty
    tol = default_tolerance(occupancy_map) if tolerance_m is None else float(tolerance_m)
    near = cKDTree(xy).sparse_distance_matrix(cKDTree(landmarks_xy), max_range_m, output_type="ndarray")
    if near.shape[0] == 0:
        return empty
    point = near["i"].astype(np.int64)
    landmark = near["j"].astype(np.int64)
    distance = near["v"].astype(np.float64)
    delta = landmarks_xy[landmark] - xy[point]
    angle = np.arctan2(delta[:, 1], delta[:, 0])
    origins = np.column_stack([xy[point], angle])
    hit = occupancy_map.raycast(origins, np.zeros((origins.shape[0], 1)), max_range_m, unknown_blocks)[:, 0]
    clear = (hit >= distance - tol) | (distance <= tol)
    return point[clear], landmark[clear], distance[clear], angle[clear]


def visible_landmarks(
    xy: NDArray[np.floating],
    heading_bins: int,
    landmarks_xy: NDArray[np.floating],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    max_range_m: float,
    tolerance_m: float | None = None,
    unknown_blocks: bool = False,
) -> VisibilityTable:
    """Landmarks inside the camera FOV, within ``max_range_m`` and not occluded, for every pose cell.

    Args:
        xy: (K, 2) lattice points; cell ``k * heading_bins + h`` looks along ``h * 2 pi / heading_bins``.
        heading_bins: headings per lattice point.
        landmarks_xy: (L, 2) landmark positions.
        occupancy_map: the map rays are cast in.
        fov_deg: full horizontal field of view; a landmark at exactly half of it still counts.
        max_range_m: r_max.
        tolerance_m: how close the ray must come to the landmark (default :func:`default_tolerance`).
        unknown_blocks: whether unknown map cells stop rays.
    """
    point, landmark, distance, angle = unoccluded_pairs(
        xy, landmarks_xy, occupancy_map, max_range_m, tolerance_m, unknown_blocks
    )
    step = 2.0 * math.pi / heading_bins
    half = 0.5 * math.radians(fov_deg)
    eps = 1e-9
    lo = np.ceil((angle - half - eps) / step).astype(np.int64)
    hi = np.floor((angle + half + eps) / step).astype(np.int64)
    count = np.clip(hi - lo + 1, 0, heading_bins)
    total = int(count.sum())
    pair = np.repeat(np.arange(point.shape[0]), count)
    offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    bins_unwrapped = np.repeat(lo, count) + offset
    heading = np.mod(bins_unwrapped, heading_bins)
    relative = angle[pair] - bins_unwrapped * step
    relative = (relative + math.pi) % (2.0 * math.pi) - math.pi
    cell = point[pair] * heading_bins + heading
    order = np.lexsort((landmark[pair], distance[pair], cell))
    return VisibilityTable(cell[order], landmark[pair][order], distance[pair][order], relative[order])
