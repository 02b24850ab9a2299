"""Occupancy grid mapping with known poses: log-odds cells, an inverse sensor model, clamping.

Each scan is integrated in two passes over its beams (compiled with numba):

1. the endpoint cell of every beam that returned (range below the usable limit) gains ``l_occ``;
2. every cell a beam crosses on its way to the endpoint (Bresenham's line, endpoint excluded)
   gains ``l_free`` (negative).

A cell is updated at most once per scan (a per-cell stamp), and a cell hit in this scan is not
also freed by a neighbouring beam, so dense scans do not erase thin walls. Log-odds are clamped
to ``[l_min, l_max]`` after every update so a cell can change its mind later (doors, people).
Beams longer than ``max_usable_range_m`` (and no-returns, when ``no_return_free_m`` > 0) clear
free space up to that length without marking an endpoint. The final grid is thresholded:
occupied above ``occupied_logodds``, free below ``free_logodds``, unknown in between or never seen.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import MapError
from vlmgloc.maps.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap

__all__ = ["GridMappingConfig", "LogOddsGrid", "build_occupancy_map", "scan_endpoints", "map_bounds"]


@dataclass(frozen=True)
class GridMappingConfig:
    """Parameters of the inverse sensor model and the final thresholds.

    Attributes:
        resolution: metres per cell.
        l_occ: log-odds added to a beam's endpoint cell (p = 0.7 -> 0.85).
        l_free: log-odds added to the cells a beam crosses (p = 0.4 -> -0.4).
        l_min, l_max: clamping bounds of a cell's log-odds.
        occupied_logodds: cells above this are occupied in the saved map.
        free_logodds: cells below this are free in the saved map.
        max_usable_range_m: longer beams clear free space up to here and mark no endpoint.
        no_return_free_m: a no-return clears this much free space (0: it is ignored).
        padding_m: margin around the observed area in the map bounds.
    """

    resolution: float = 0.05
    l_occ: float = 0.85
    l_free: float = -0.4
    l_min: float = -4.0
    l_max: float = 4.0
    occupied_logodds: float = 0.5
    free_logodds: float = -0.3
    max_usable_range_m: float = 30.0
    no_return_free_m: float = 0.0
    padding_m: float = 1.0

    def __post_init__(self) -> None:
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise MapError(f"grid mapping resolution must be positive, got {self.resolution}")
        if not self.l_occ > 0 or not self.l_free < 0:
            raise MapError(f"need l_occ > 0 and l_free < 0, got l_occ={self.l_occ}, l_free={self.l_free}")
        if not self.l_min < self.free_logodds < self.occupied_logodds < self.l_max:
            raise MapError(
                "need l_min < free_logodds < occupied_logodds < l_max, got "
                f"{self.l_min}, {self.free_logodds}, {self.occupied_logodds}, {self.l_max}"
            )
        if self.max_usable_range_m <= 0 or self.no_return_free_m < 0:
            raise MapError("max_usable_range_m must be positive and no_return_free_m not negative")


def scan_endpoints(
    pose: NDArray[np.float64], ranges: NDArray[np.float64], angles: NDArray[np.float64], config: GridMappingConfig
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """World endpoints ``(B, 2)`` of a scan's beams and whether each marks an obstacle.

    NaN beams (no return) become ``no_return_free_m`` long, no-hit beams (or dropped when that is 0:
    their endpoint is the sensor itself); beams beyond the usable range are cut there, no-hit.
    """
    r = np.asarray(ranges, dtype=np.float64)
    no_return = ~np.isfinite(r)
    hit = ~no_return & (r < config.max_usable_range_m)
    length = np.where(
        no_return, config.no_return_free_m, np.minimum(np.where(no_return, 0.0, r), config.max_usable_range_m)
    )
    heading = pose[2] + angles
    xy = np.stack([pose[0] + length * np.cos(heading), pose[1] + length * np.sin(heading)], axis=-1)
    return xy, hit


def map_bounds(
    poses: ArrayLike, scans: Iterable[tuple[NDArray[np.float64], NDArray[np.float64]]], config: GridMappingConfig
) -> tuple[float, float, float, float]:
    """``(x_min, y_min, x_max, y_max)`` covering every pose and beam endpoint, plus padding."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    lo = poses[:, :2].min(axis=0) if len(poses) else np.zeros(2)
    hi = poses[:, :2].max(axis=0) if len(poses) else np.zeros(2)
    for pose, (ranges, angles) in zip(poses, scans):
        xy, _ = scan_endpoints(pose, ranges, angles, config)
        if len(xy):
            lo = np.minimum(lo, xy.min(axis=0))
            hi = np.maximum(hi, xy.max(axis=0))
    pad = config.padding_m
    return float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad)


@numba.njit(cache=True, nogil=True)
def _integrate_scan(
    logodds: NDArray[np.float32],
    stamp: NDArray[np.int32],
    scan_id: np.int32,
    c0: int,
    r0: int,
    end_c: NDArray[np.int64],
    end_r: NDArray[np.int64],
    hit: NDArray[np.bool_],
    l_occ: np.float32,
    l_free: np.float32,
    l_min: np.float32,
    l_max: np.float32,
) -> None:  # pragma: no cover - compiled
    height, width = logodds.shape
    n = end_c.shape[0]
    for b in range(n):
        if not hit[b]:
            continue
        c, r = end_c[b], end_r[b]
        if 0 <= c < width and 0 <= r < height and stamp[r, c] != scan_id:
            stamp[r, c] = scan_id
            value = logodds[r, c] + l_occ
            logodds[r, c] = l_max if value > l_max else value
    for b in range(n):
        c1, r1 = end_c[b], end_r[b]
        dc = abs(c1 - c0)
        dr = -abs(r1 - r0)
        sc = 1 if c0 < c1 else -1
        sr = 1 if r0 < r1 else -1
        err = dc + dr
        c, r = c0, r0
        while not (c == c1 and r == r1):
            if 0 <= c < width and 0 <= r < height and stamp[r, c] != scan_id:
                stamp[r, c] = scan_id
                value = logodds[r, c] + l_free
                logodds[r, c] = l_min if value < l_min else value
            e2 = 2 * err
            if e2 >= dr:
                err += dr
                c += sc
            if e2 <= dc:
                err += dc
                r += sr


class LogOddsGrid:
    """A log-odds occupancy grid that scans are integrated into one at a time.

    Cells never touched by a beam stay unknown. The grid's axes follow :class:`OccupancyMap`
    (row 0 = lowest y, origin = lower-left corner, yaw 0).
    """

    def __init__(self, bounds: tuple[float, float, float, float], config: GridMappingConfig):
        x_min, y_min, x_max, y_max = bounds
        if not (x_max > x_min and y_max > y_min):
            raise MapError(f"empty map bounds {bounds}")
        self.config = config
        self.origin = (float(x_min), float(y_min), 0.0)
        width = int(math.ceil((x_max - x_min) / config.resolution))
        height = int(math.ceil((y_max - y_min) / config.resolution))
        if width * height > 400_000_000:
            raise MapError(f"map of {width}x{height} cells is too large; use a coarser resolution")
        self.logodds = np.zeros((height, width), dtype=np.float32)
        self._stamp = np.zeros((height, width), dtype=np.int32)
        self.scans_integrated = 0

    def _cells(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        col = np.floor((xy[..., 0] - self.origin[0]) / self.config.resolution).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.config.resolution).astype(np.int64)
        return col, row

    def integrate(self, pose: ArrayLike, ranges: ArrayLike, angles: ArrayLike) -> None:
        """Add one scan taken at sensor pose ``pose`` (map frame) with beams at ``angles``."""
        pose = np.asarray(pose, dtype=np.float64)
        ranges = np.asarray(ranges, dtype=np.float64)
        angles = np.asarray(angles, dtype=np.float64)
        if ranges.shape != angles.shape:
            raise MapError(f"scan has {ranges.size} ranges but {angles.size} angles")
        xy, hit = scan_endpoints(pose, ranges, angles, self.config)
        end_c, end_r = self._cells(xy)
        c0, r0 = self._cells(pose[:2])
        self.scans_integrated += 1
        scan_id = self.scans_integrated
        _integrate_scan(
            self.logodds,
            self._stamp,
            np.int32(scan_id),
            int(c0),
            int(r0),
            end_c,
            end_r,
            hit,
            np.float32(self.config.l_occ),
            np.float32(self.config.l_free),
            np.float32(self.config.l_min),
            np.float32(self.config.l_max),
        )

    @property
    def observed(self) -> NDArray[np.bool_]:
        """Cells any beam has touched."""
        return self._stamp > 0

    def to_occupancy_map(self) -> OccupancyMap:
        """Threshold into a trinary :class:`OccupancyMap` (0 free, 100 occupied, -1 unknown)."""
        grid = np.full(self.logodds.shape, UNKNOWN, dtype=np.int8)
        observed = self.observed
        grid[observed & (self.logodds < self.config.free_logodds)] = FREE
        grid[observed & (self.logodds > self.config.occupied_logodds)] = OCCUPIED
        return OccupancyMap(grid, self.config.resolution, self.origin)


def build_occupancy_map(
    poses: ArrayLike,
    ranges: ArrayLike,
    angles: ArrayLike,
    config: GridMappingConfig | None = None,
    bounds: tuple[float, float, float, float] | None = None,
) -> OccupancyMap:
    """Map ``N`` scans ``ranges (N, B)`` (NaN = no return) taken at known sensor poses ``(N, 3)``.

    ``angles`` is ``(B,)``, shared by all scans. ``bounds`` defaults to every pose and endpoint plus
    ``config.padding_m``.
    """
    config = config or GridMappingConfig()
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    if ranges.ndim != 2 or ranges.shape[0] != len(poses) or ranges.shape[1] != angles.shape[0]:
        raise MapError(f"need ranges (N, B) for {len(poses)} poses and {angles.shape[0]} angles, got {ranges.shape}")
    if len(poses) == 0:
        raise MapError("no scans to build a map from")
    if bounds is None:
        bounds = map_bounds(poses, ((r, angles) for r in ranges), config)
    grid = LogOddsGrid(bounds, config)
    for pose, scan in zip(poses, ranges):
        grid.integrate(pose, scan, angles)
    return grid.to_occupancy_map()
