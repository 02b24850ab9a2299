"""Compiled 2D raycasting on an occupancy grid (numba), many rays in one call.

Rays march in grid units: long jumps through open space using the Euclidean distance to the
nearest blocking cell (a safe radius), exact cell-by-cell (Amanatides-Woo) steps near walls.
The returned distance is the exact entry into the first blocking cell, or ``max_range`` when no
blocking cell lies within ``max_range`` (a ray that leaves the map is a no-hit).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["cast_rays"]

_LANES = 8
"""Rays marched together per thread: their memory loads overlap instead of waiting in one chain."""


@numba.njit(cache=True, parallel=True, fastmath=True, nogil=True)
def _cast(
    safe_cells: NDArray[np.float32],
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    angle: NDArray[np.float64],
    max_t: float,
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    n = gx.shape[0]
    height, width = safe_cells.shape
    out = np.empty(n, dtype=np.float64)
    n_blocks = (n + _LANES - 1) // _LANES
    for block in numba.prange(n_blocks):
        base = block * _LANES
        t = np.zeros(_LANES)
        active = np.zeros(_LANES, dtype=np.bool_)
        dir_x = np.empty(_LANES)
        dir_y = np.empty(_LANES)
        inv_x = np.empty(_LANES)
        inv_y = np.empty(_LANES)
        next_x = np.empty(_LANES)
        next_y = np.empty(_LANES)
        for k in range(_LANES):
            i = base + k
            if i < n:
                active[k] = True
                dir_x[k] = math.cos(angle[i])
                dir_y[k] = math.sin(angle[i])
                # 0 marks an axis the ray never crosses (parallel to the grid lines)
                inv_x[k] = 1.0 / dir_x[k] if abs(dir_x[k]) > 1e-12 else 0.0
                inv_y[k] = 1.0 / dir_y[k] if abs(dir_y[k]) > 1e-12 else 0.0
                next_x[k] = 1.0 if dir_x[k] > 0 else 0.0
                next_y[k] = 1.0 if dir_y[k] > 0 else 0.0
                out[i] = max_t
        remaining = min(_LANES, n - base)
        while remaining > 0:
            for k in range(_LANES):
                if not active[k]:
                    continue
                i = base + k
                tk = t[k]
                px = gx[i] + tk * dir_x[k]
                py = gy[i] + tk * dir_y[k]
                done = px < 0.0 or py < 0.0 or tk >= max_t
                if not done:
                    ci = int(px)
                    ri = int(py)
                    if ci >= width or ri >= height:
                        done = True
                    else:
                        gap = safe_cells[ri, ci]
                        if gap == 0.0:
                            out[i] = tk
                            done = True
                        else:
                            # no blocking cell is closer to p than: centre gap - |p - centre| - half diagonal
                            ox = px - ci - 0.5
                            oy = py - ri - 0.5
                            jump = gap - math.sqrt(ox * ox + oy * oy) - 0.7072
                            # the exact step to the next cell boundary along the ray
                            tx = (ci + next_x[k] - px) * inv_x[k]
                            ty = (ri + next_y[k] - py) * inv_y[k]
                            if tx < 0.0 or inv_x[k] == 0.0:
                                tx = 1e30
                            if ty < 0.0 or inv_y[k] == 0.0:
                                ty = 1e30
                            step = tx if tx < ty else ty
                            t[k] = tk + (jump if jump > step else step) + 1e-7
                if done:
                    active[k] = False
                    remaining -= 1
    return out


def cast_rays(
    safe_cells: np.ndarray,
    grid_x: np.ndarray,
    grid_y: np.ndarray,
    grid_angle: np.ndarray,
    max_range_cells: float,
) -> np.ndarray:
    """Cast rays in grid units; returns distances in cells (``max_range_cells`` for no hit).

    Args:
        safe_cells: (H, W) float32 distance in cells from each cell centre to the nearest blocking
            cell centre; 0 exactly at blocking cells (row 0 = lowest y).
        grid_x, grid_y: ray starts in continuous grid coordinates (cell (c, r) spans [c, c+1) x [r, r+1)).
        grid_angle: ray directions in the grid frame (radians).
        max_range_cells: ray length limit in cells.
    """
    shape = np.broadcast(grid_x, grid_y, grid_angle).shape
    gx = np.ascontiguousarray(np.broadcast_to(grid_x, shape), dtype=np.float64).ravel()
    gy = np.ascontiguousarray(np.broadcast_to(grid_y, shape), dtype=np.float64).ravel()
    ang = np.ascontiguousarray(np.broadcast_to(grid_angle, shape), dtype=np.float64).ravel()
    out = _cast(
        np.ascontiguousarray(safe_cells, dtype=np.float32),
        gx,
        gy,
        ang,
        float(max_range_cells),
    )
    return out.reshape(shape)
