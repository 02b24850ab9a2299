"""Simulated odometry and planar range scans.

Odometry follows the shared odometry motion model (:mod:`vlmgloc.odometry`; Thrun, Burgard, Fox:
Probabilistic Robotics, Table 5.6) applied to the ground-truth increments, plus a per-sequence
scale bias and heading drift (a miscalibrated wheel/leg radius, a gyro bias); the noisy increments are accumulated into
the raw ``odom`` pose, which starts at the origin of its own frame. Scans are raycast in the true
world (walls, furniture footprints, people) with Gaussian range noise growing with range, random
dropouts, and no-returns past the maximum range.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vlmgloc.maps import OccupancyMap
from vlmgloc.odometry import synthesize_odometry
from vlmgloc.sim.config import OdometryDrift, ScanConfig

__all__ = ["simulate_odometry", "scan_angles", "simulate_scans", "ray_disc_ranges"]


def simulate_odometry(gt: NDArray[np.float64], noise: OdometryDrift, rng: np.random.Generator) -> NDArray[np.float64]:
    """Raw odometry poses ``(T, 3)`` for ground-truth poses ``gt``; odom[0] = (0, 0, 0).

    Draws the sequence's scale bias and heading drift, then the per-step noise of the shared model.
    """
    if len(gt) < 2:
        return np.zeros((len(gt), 3))
    scale = 1.0 + noise.scale_bias_std * float(rng.standard_normal())
    yaw_bias = noise.yaw_bias_std_rad_per_m * float(rng.standard_normal())
    return synthesize_odometry(gt, noise, rng, scale=scale, yaw_bias_per_m=yaw_bias)


def scan_angles(cfg: ScanConfig) -> tuple[float, float, NDArray[np.float64]]:
    """(angle_min, angle_increment, angles) of the beams: a full circle has no duplicate end beam."""
    fov = np.radians(cfg.fov_deg)
    if cfg.fov_deg >= 360.0:
        inc = 2 * np.pi / cfg.beams
        angle_min = -np.pi
    else:
        inc = fov / (cfg.beams - 1)
        angle_min = -0.5 * fov
    return float(angle_min), float(inc), np.asarray(angle_min + inc * np.arange(cfg.beams), dtype=np.float64)


def ray_disc_ranges(
    origins: NDArray[np.float64], angles: NDArray[np.float64], centres: NDArray[np.float64], radius: float
) -> NDArray[np.float64]:
    """Range along each ray to the nearest of the discs (inf where none is hit).

    Args:
        origins: (T, 2) ray origins; angles: (T, B) world-frame ray directions;
        centres: (T, P, 2) disc centres per origin (NaN rows are ignored).
    """
    if centres.shape[1] == 0:
        return np.full(angles.shape, np.inf)
    dx, dy = np.cos(angles)[..., None], np.sin(angles)[..., None]  # (T, B, 1)
    ox = centres[:, None, :, 0] - origins[:, None, None, 0]  # (T, 1, P)
    oy = centres[:, None, :, 1] - origins[:, None, None, 1]
    along = ox * dx + oy * dy  # (T, B, P)
    perp2 = ox**2 + oy**2 - along**2
    half = np.sqrt(np.maximum(radius**2 - perp2, 0.0))
    hit = (perp2 <= radius**2) & (along - half > 0.0)
    dist = np.where(hit, along - half, np.inf)
    return np.nanmin(np.where(np.isnan(dist), np.inf, dist), axis=-1)


def simulate_scans(
    occ: OccupancyMap,
    poses: NDArray[np.float64],
    cfg: ScanConfig,
    rng: np.random.Generator,
    people: NDArray[np.float64] | None = None,
    person_radius: float = 0.25,
) -> NDArray[np.float64]:
    """Ranges ``(T, B)`` with NaN for no-return; ``people`` (T, P, 2) are discs that block beams too."""
    _, _, angles = scan_angles(cfg)
    true = occ.raycast(poses, angles, cfg.range_max_m, unknown_blocks=True)
    if people is not None and people.shape[1] > 0:
        world_angles = poses[:, 2:3] + angles[None, :]
        true = np.minimum(true, ray_disc_ranges(poses[:, :2], world_angles, people, person_radius))
    sigma = cfg.sigma_m + cfg.sigma_per_m2 * true**2
    ranges = true + sigma * rng.standard_normal(true.shape)
    no_return = (true >= cfg.range_max_m - 1e-9) | (rng.random(true.shape) < cfg.dropout)
    ranges = np.where(no_return | (ranges < cfg.range_min_m) | (ranges >= cfg.range_max_m), np.nan, ranges)
    return ranges
