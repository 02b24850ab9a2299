"""The one odometry motion model (Probabilistic Robotics, Table 5.6), shared by filter, simulator and importers.

A step between two poses is split into ``(rot1, trans, rot2)``: turn towards the direction of
travel, drive ``trans >= 0``, turn to the new heading. A step that goes backwards therefore has
``|rot1|`` close to pi; as in ROS amcl, the rotations that *scale the noise* are folded into
``[0, pi/2]`` (:func:`folded_rotation`), so reversing is not treated as two half turns. A step
shorter than :data:`STILL_M` is a pure rotation (``rot1 = 0``).

Noise: each part gets zero-mean Gaussian noise with standard deviation
``sqrt(a1 rot1^2 + a2 trans^2)``, ``sqrt(a3 trans^2 + a4 (rot1^2 + rot2^2))``,
``sqrt(a1 rot2^2 + a2 trans^2)`` (the alphas are variances per squared unit of motion), floored by
``min_rotation_std_rad`` / ``min_translation_std_m`` (:class:`OdometryNoise`).

Users: the particle filter moves every particle by one noisy increment
(:func:`vlmgloc.filter.motion.sample_motion_model_odometry`); the simulator and the CARMEN importer
turn a true trajectory into drifting odometry (:func:`synthesize_odometry`). Every draw comes from
the ``rng`` passed in.
"""

from __future__ import annotations

import math
from typing import Annotated, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from vlmgloc.errors import TrajectoryError
from vlmgloc.geometry import se2_relative, wrap_angle

__all__ = [
    "STILL_M",
    "Alphas",
    "OdometryNoise",
    "odometry_increment",
    "odometry_increments",
    "folded_rotation",
    "increment_std",
    "sample_increments",
    "integrate_increments",
    "synthesize_odometry",
]

STILL_M = 1e-9
"""A step shorter than this (metres) is a pure rotation: it has no direction of travel."""

_Alpha = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Alphas = tuple[_Alpha, _Alpha, _Alpha, _Alpha]
"""``(a1, a2, a3, a4)``, each finite and >= 0."""
_Value = TypeVar("_Value", float, NDArray[np.float64])


class OdometryNoise(BaseModel):
    """Noise of the odometry motion model, as variances per squared unit of motion.

    ``alphas = (a1, a2, a3, a4)``: rotation variance per rad^2 of rotation, rotation variance
    (rad^2) per m^2 of translation, translation variance per m^2 of translation, translation
    variance (m^2) per rad^2 of rotation. The floors apply to every step that moves.
    The filter's ``config.motion`` and the simulator's ``odometry`` section are this type.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    alphas: Alphas = (0.01, 0.0005, 0.005, 0.0001)
    min_translation_std_m: float = Field(0.0, ge=0.0, description="floor on translation noise per step")
    min_rotation_std_rad: float = Field(0.0, ge=0.0, description="floor on rotation noise per step")


def odometry_increment(previous: NDArray[np.float64], current: NDArray[np.float64]) -> tuple[float, float, float]:
    """``(rot1, trans, rot2)`` between two poses: the scalar twin of :func:`odometry_increments`.

    The filter calls this once per step, where numpy's per-call overhead would dominate.
    """
    dx = float(current[0] - previous[0])
    dy = float(current[1] - previous[1])
    trans = math.hypot(dx, dy)
    rot1 = _wrap(math.atan2(dy, dx) - float(previous[2])) if trans > STILL_M else 0.0
    rot2 = _wrap(_wrap(float(current[2]) - float(previous[2])) - rot1)
    return rot1, trans, rot2


def odometry_increments(poses: ArrayLike) -> NDArray[np.float64]:
    """``(N-1, 3)`` steps ``(rot1, trans, rot2)`` between consecutive poses ``(N, 3)``."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    rel = se2_relative(poses[:-1], poses[1:])
    trans = np.hypot(rel[:, 0], rel[:, 1])
    rot1 = np.where(trans > STILL_M, np.arctan2(rel[:, 1], rel[:, 0]), 0.0)
    rot2 = wrap_angle(rel[:, 2] - rot1)
    return np.column_stack([rot1, trans, rot2])


def _wrap(angle: float) -> float:
    """A scalar angle in (-pi, pi] (scalar twin of ``geometry.wrap_angle``, without numpy overhead)."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def folded_rotation(rotation: _Value) -> _Value:
    """``min(|r|, |pi - |r||)``: the size of a rotation for noise purposes (a reversal is a small rotation)."""
    if isinstance(rotation, np.ndarray):
        r = np.abs(rotation)
        return np.minimum(r, np.abs(np.pi - r))
    r = abs(rotation)
    return min(r, abs(math.pi - r))


def increment_std(rot1: _Value, trans: _Value, rot2: _Value, noise: OdometryNoise) -> tuple[_Value, _Value, _Value]:
    """Standard deviations ``(rot1, trans, rot2)`` of the noise of steps (scalars, or arrays of steps).

    The floors apply as given; a caller that must not move a still robot checks that first.
    """
    a1, a2, a3, a4 = noise.alphas
    r1, r2 = folded_rotation(rot1), folded_rotation(rot2)
    if isinstance(trans, np.ndarray):
        sd_rot1 = np.maximum(np.sqrt(a1 * r1**2 + a2 * trans**2), noise.min_rotation_std_rad)
        sd_trans = np.maximum(np.sqrt(a3 * trans**2 + a4 * (r1**2 + r2**2)), noise.min_translation_std_m)
        sd_rot2 = np.maximum(np.sqrt(a1 * r2**2 + a2 * trans**2), noise.min_rotation_std_rad)
        return sd_rot1, sd_trans, sd_rot2
    return (
        max(math.sqrt(a1 * r1**2 + a2 * trans**2), noise.min_rotation_std_rad),
        max(math.sqrt(a3 * trans**2 + a4 * (r1**2 + r2**2)), noise.min_translation_std_m),
        max(math.sqrt(a1 * r2**2 + a2 * trans**2), noise.min_rotation_std_rad),
    )


def sample_increments(
    increments: NDArray[np.float64],
    noise: OdometryNoise,
    rng: np.random.Generator,
    scale: float = 1.0,
    yaw_bias_per_m: float = 0.0,
) -> NDArray[np.float64]:
    """Noisy steps ``(M, 3)``: Gaussian noise per step, then a systematic scale and heading drift.

    ``scale`` multiplies every noisy translation (a miscalibrated wheel radius); ``yaw_bias_per_m``
    adds a heading drift per metre of true travel to ``rot2`` (a gyro bias). One ``(M, 3)`` draw.
    """
    rot1, trans, rot2 = increments[:, 0], increments[:, 1], increments[:, 2]
    std_rot1, std_trans, std_rot2 = increment_std(rot1, trans, rot2, noise)
    draws = rng.standard_normal((len(increments), 3))
    return np.column_stack(
        [
            rot1 + std_rot1 * draws[:, 0],
            (trans + std_trans * draws[:, 1]) * scale,
            rot2 + std_rot2 * draws[:, 2] + yaw_bias_per_m * trans,
        ]
    )


def integrate_increments(increments: NDArray[np.float64], start: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """Chain steps ``(M, 3)`` from ``start`` into poses ``(M + 1, 3)`` (dead reckoning)."""
    start = np.asarray(start, dtype=np.float64).reshape(3)
    rot1, trans, rot2 = increments[:, 0], increments[:, 1], increments[:, 2]
    turned = np.concatenate([[0.0], np.cumsum(rot1 + rot2)])
    direction = start[2] + turned[:-1] + rot1
    x = start[0] + np.concatenate([[0.0], np.cumsum(trans * np.cos(direction))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(trans * np.sin(direction))])
    return np.stack([x, y, wrap_angle(start[2] + turned)], axis=-1)


def synthesize_odometry(
    poses: ArrayLike,
    noise: OdometryNoise,
    rng: np.random.Generator,
    start: ArrayLike = (0.0, 0.0, 0.0),
    scale: float = 1.0,
    yaw_bias_per_m: float = 0.0,
) -> NDArray[np.float64]:
    """Drifting odometry poses ``(N, 3)`` measured along the true ``poses``, first pose ``start``.

    The true steps get noise (:func:`sample_increments`) and are chained, so errors accumulate as
    real dead reckoning does. With zero noise the result is the trajectory moved rigidly onto ``start``.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(poses)):
        raise TrajectoryError("cannot synthesize odometry from poses with NaN or infinite values")
    if len(poses) == 0:
        return np.zeros((0, 3))
    steps = sample_increments(odometry_increments(poses), noise, rng, scale, yaw_bias_per_m)
    return integrate_increments(steps, start)
