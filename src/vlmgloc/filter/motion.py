"""Particles moved by the odometry motion model (:mod:`vlmgloc.odometry`; Probabilistic Robotics, Table 5.6)."""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import MotionConfig
from vlmgloc.odometry import STILL_M, increment_std, odometry_increment

__all__ = ["odometry_increment", "sample_motion_model_odometry"]


@numba.njit(cache=True, fastmath=True, nogil=True)
def _apply_motion(
    poses: NDArray[np.float64],
    noise: NDArray[np.float64],
    rot1: float,
    trans: float,
    rot2: float,
    sd_rot1: float,
    sd_trans: float,
    sd_rot2: float,
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    n = poses.shape[0]
    out = np.empty_like(poses)
    two_pi = 2.0 * math.pi
    for i in range(n):
        heading = poses[i, 2] + rot1 + sd_rot1 * noise[0, i]
        tr = trans + sd_trans * noise[1, i]
        out[i, 0] = poses[i, 0] + tr * math.cos(heading)
        out[i, 1] = poses[i, 1] + tr * math.sin(heading)
        theta = heading + rot2 + sd_rot2 * noise[2, i]
        theta = (theta + math.pi) % two_pi - math.pi
        out[i, 2] = theta if theta > -math.pi else math.pi
    return out


def sample_motion_model_odometry(
    poses: NDArray[np.float64],
    previous_odom: NDArray[np.float64],
    odom: NDArray[np.float64],
    config: MotionConfig,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """Move every particle by the odometry increment with sampled noise; returns new (N, 3) poses.

    The noise is :func:`vlmgloc.odometry.increment_std` (Table 5.6, rotations folded as in ROS amcl),
    floored by ``min_*_std`` while the robot moves so that a cloud never stops diffusing into a
    single point. A stationary robot adds no noise. ``odometry_increment`` is re-exported here.
    """
    rot1, trans, rot2 = odometry_increment(previous_odom, odom)
    n = len(poses)
    if trans <= STILL_M and abs(rot2) <= 1e-12:
        return poses.copy()
    sd_rot1, sd_trans, sd_rot2 = increment_std(rot1, trans, rot2, config)
    noise = rng.standard_normal((3, n))
    return _apply_motion(
        np.ascontiguousarray(poses, dtype=np.float64),
        noise,
        rot1,
        trans,
        rot2,
        float(sd_rot1),
        float(sd_trans),
        float(sd_rot2),
    )
