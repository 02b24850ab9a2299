"""The odometry motion model (Probabilistic Robotics, Table 5.6 sample_motion_model_odometry)."""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import MotionConfig

__all__ = ["odometry_increment", "sample_motion_model_odometry"]

_STATIONARY_M = 1e-9


def odometry_increment(previous: NDArray[np.float64], current: NDArray[np.float64]) -> tuple[float, float, float]:
    """``(rot1, trans, rot2)`` between two raw odometry poses.

    For an (almost) pure rotation ``rot1`` is 0 and the whole turn is ``rot2``: ``atan2`` of a
    zero translation is meaningless and would otherwise inject a spurious first rotation.
    """
    dx = float(current[0] - previous[0])
    dy = float(current[1] - previous[1])
    trans = math.hypot(dx, dy)
    rot1 = _wrap(math.atan2(dy, dx) - float(previous[2])) if trans > _STATIONARY_M else 0.0
    rot2 = _wrap(_wrap(float(current[2]) - float(previous[2])) - rot1)
    return rot1, trans, rot2


def _wrap(angle: float) -> float:
    """A scalar angle in (-pi, pi] (scalar twin of ``geometry.wrap_angle``, without numpy overhead)."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@numba.njit(cache=True, fastmath=True, nogil=True)
def _apply_motion(poses, noise, rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2):  # pragma: no cover - compiled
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


def _folded(rotation: float) -> float:
    """``min(|rotation|, |pi - |rotation||)``: a reversal is a small rotation for noise purposes."""
    r = abs(rotation)
    return min(r, abs(math.pi - r))


def sample_motion_model_odometry(
    poses: NDArray[np.float64],
    previous_odom: NDArray[np.float64],
    odom: NDArray[np.float64],
    config: MotionConfig,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """Move every particle by the odometry increment with sampled noise; returns new (N, 3) poses.

    Noise standard deviations follow Table 5.6: ``sd_rot1 = sqrt(a1 rot1^2 + a2 trans^2)``,
    ``sd_trans = sqrt(a3 trans^2 + a4 (rot1^2 + rot2^2))``, ``sd_rot2 = sqrt(a1 rot2^2 + a2 trans^2)``
    (the alphas are variances per squared motion), floored by ``min_*_std`` while the robot moves
    so that a cloud never stops diffusing into a single point. A stationary robot adds no noise.
    As in ROS amcl, the rotations that scale the noise are folded into [0, pi/2] so that driving
    backwards (rot1 close to pi) is not treated as a half turn.
    """
    rot1, trans, rot2 = odometry_increment(previous_odom, odom)
    n = len(poses)
    if trans <= _STATIONARY_M and abs(rot2) <= 1e-12:
        return poses.copy()
    a1, a2, a3, a4 = config.alphas
    n_rot1, n_rot2 = _folded(rot1), _folded(rot2)
    sd_rot1 = max(math.sqrt(a1 * n_rot1**2 + a2 * trans**2), config.min_rotation_std_rad)
    sd_trans = max(math.sqrt(a3 * trans**2 + a4 * (n_rot1**2 + n_rot2**2)), config.min_translation_std_m)
    sd_rot2 = max(math.sqrt(a1 * n_rot2**2 + a2 * trans**2), config.min_rotation_std_rad)
    noise = rng.standard_normal((3, n))
    return _apply_motion(np.ascontiguousarray(poses, dtype=np.float64), noise, rot1, trans, rot2,
                         float(sd_rot1), float(sd_trans), float(sd_rot2))
