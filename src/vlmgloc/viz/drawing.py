"""Pure numpy helpers the viewers share: map colours, covariance ellipses, scans in the map frame,
particle subsampling for display. No plotting or Foxglove imports here."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import se2_apply
from vlmgloc.maps import OccupancyMap

__all__ = [
    "OCCUPIED_RGBA",
    "FREE_RGBA",
    "UNKNOWN_RGBA",
    "PERMANENCE_COLORS",
    "PERMANENCE_NAMES",
    "occupancy_rgba",
    "covariance_ellipse",
    "scan_in_map",
    "display_subset",
]

OCCUPIED_RGBA = (38, 38, 38, 255)
FREE_RGBA = (255, 255, 255, 255)
UNKNOWN_RGBA = (200, 200, 200, 255)

PERMANENCE_COLORS = {"S": "#2c7bb6", "QS": "#fdae61", "D": "#d7191c", None: "#7b3294"}
"""Landmark colours: static blue, quasi-static orange, dynamic red, no permanence (grocery products) purple."""
PERMANENCE_NAMES = {"S": "static", "QS": "quasi-static", "D": "dynamic", None: "product"}


def occupancy_rgba(occupancy_map: OccupancyMap) -> NDArray[np.uint8]:
    """(H, W, 4) RGBA of the map, row 0 = lowest y (occupied dark, free white, unknown light grey)."""
    rgba = np.empty(occupancy_map.grid.shape + (4,), dtype=np.uint8)
    rgba[...] = UNKNOWN_RGBA
    rgba[occupancy_map.free_mask] = FREE_RGBA
    rgba[occupancy_map.occupied_mask] = OCCUPIED_RGBA
    return rgba


def covariance_ellipse(covariance_xy: NDArray[np.float64], n_sigma: float = 2.0) -> tuple[float, float, float]:
    """(major, minor, angle): full axis lengths (m) of the ``n_sigma`` ellipse of a (2, 2) covariance
    and the major axis' direction (rad). Negative eigenvalues (round-off) count as zero."""
    cov = np.asarray(covariance_xy, dtype=np.float64)[:2, :2]
    cov = 0.5 * (cov + cov.T)
    values, vectors = np.linalg.eigh(cov)
    values = np.clip(values, 0.0, None)
    major_vec = vectors[:, 1]
    angle = math.atan2(major_vec[1], major_vec[0])
    return 2.0 * n_sigma * math.sqrt(values[1]), 2.0 * n_sigma * math.sqrt(values[0]), angle


def scan_in_map(points_robot: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """(B, 2) scan end points moved from the robot frame into the map frame at ``pose``."""
    points = np.asarray(points_robot, dtype=np.float64).reshape(-1, 2)
    if not len(points):
        return points
    return se2_apply(np.asarray(pose, dtype=np.float64), points)


def display_subset(n: int, cap: int) -> NDArray[np.int64]:
    """Indices of at most ``cap`` of ``n`` items, evenly spread (all of them when ``n <= cap``).

    Particles are in no spatial order, so an even stride is an unbiased thinning for display; it needs
    no random draw and picks the same particles for the same cloud.
    """
    if cap <= 0 or n <= cap:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(np.int64))
