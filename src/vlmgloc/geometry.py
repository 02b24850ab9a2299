"""Vectorized SE(2) helpers. A pose is ``[x, y, theta]`` (metres, radians, counter-clockwise).

Every pose function accepts a single pose of shape ``(3,)`` or a stack of shape ``(..., 3)`` and
broadcasts like numpy; ``largest_xy_std`` takes a stack of pose covariances, ``ellipse_semi_major`` one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "wrap_angle",
    "angle_diff",
    "se2_compose",
    "se2_inverse",
    "se2_relative",
    "se2_apply",
    "circular_mean",
    "yaw_to_quaternion",
    "quaternion_to_yaw",
    "ELLIPSE_CHI2_95",
    "ellipse_semi_major",
    "largest_xy_std",
]

FloatArray = NDArray[np.float64]

ELLIPSE_CHI2_95 = -2.0 * math.log(0.05)
"""chi-square quantile, 2 degrees of freedom, 0.95 (5.991): the 95 % ellipse of a 2-D Gaussian."""


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles into ``(-pi, pi]``."""
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi
    # remainder maps +pi to -pi; the half-open interval we promise is (-pi, pi].
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


def angle_diff(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """The wrapped difference ``a - b`` in ``(-pi, pi]``."""
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))


def se2_compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``a ⊕ b``: the pose ``b`` (expressed in frame ``a``) expressed in the world frame."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def se2_inverse(a: ArrayLike) -> FloatArray:
    """``a⁻¹`` such that ``a ⊕ a⁻¹ = a⁻¹ ⊕ a = identity``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def se2_relative(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``a⁻¹ ⊕ b``: the motion from ``a`` to ``b`` expressed in ``a``'s frame."""
    return se2_compose(se2_inverse(a), b)


def se2_apply(pose: ArrayLike, points: ArrayLike) -> FloatArray:
    """Transform points from the frame of ``pose`` into the world frame.

    ``pose`` (3,) with ``points`` (N, 2) gives (N, 2); ``pose`` (P, 3) with ``points`` (N, 2)
    or (P, N, 2) gives (P, N, 2).
    """
    pose = np.asarray(pose, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    c = np.cos(pose[..., 2])[..., None]
    s = np.sin(pose[..., 2])[..., None]
    x = pose[..., 0][..., None] + c * pts[..., 0] - s * pts[..., 1]
    y = pose[..., 1][..., None] + s * pts[..., 0] + c * pts[..., 1]
    return np.stack([x, y], axis=-1)


def circular_mean(angles: ArrayLike, weights: ArrayLike | None = None, axis: int | None = None) -> FloatArray:
    """Weighted circular mean of angles, in ``(-pi, pi]`` (0 where the resultant vanishes)."""
    a = np.asarray(angles, dtype=np.float64)
    w = np.ones_like(a) if weights is None else np.broadcast_to(np.asarray(weights, dtype=np.float64), a.shape)
    s = np.sum(w * np.sin(a), axis=axis)
    c = np.sum(w * np.cos(a), axis=axis)
    return wrap_angle(np.arctan2(s, c))


def yaw_to_quaternion(yaw: ArrayLike) -> FloatArray:
    """Quaternion ``(qx, qy, qz, qw)`` of a rotation by ``yaw`` about +z."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def quaternion_to_yaw(q: ArrayLike) -> FloatArray:
    """Yaw (rotation about +z) of quaternions ``(..., 4)`` ordered ``(qx, qy, qz, qw)``, any norm."""
    quaternions = np.asarray(q, dtype=np.float64)
    unit: FloatArray = quaternions / np.linalg.norm(quaternions, axis=-1, keepdims=True)
    qx, qy, qz, qw = unit[..., 0], unit[..., 1], unit[..., 2], unit[..., 3]
    return wrap_angle(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


def largest_xy_std(covariances: ArrayLike) -> FloatArray:
    """The standard deviation along the worst x-y direction of each pose covariance ``(..., 3, 3)`` (or
    ``(..., 2, 2)``): the square root of the larger eigenvalue of its x-y block (round-off below zero
    counts as zero; a covariance with a non-finite entry gives NaN)."""
    xy = np.asarray(covariances, dtype=np.float64)[..., :2, :2]
    out = np.full(xy.shape[:-2], np.nan)
    finite = np.all(np.isfinite(xy), axis=(-2, -1))
    if np.any(finite):
        out[finite] = np.sqrt(np.maximum(np.linalg.eigvalsh(xy[finite])[..., -1], 0.0))
    return out


def ellipse_semi_major(covariance: ArrayLike, chi2: float = ELLIPSE_CHI2_95) -> float:
    """Semi-major axis of the x-y confidence ellipse ``e^T S^-1 e <= chi2`` of one pose covariance
    (3x3 over ``(x, y, theta)`` or 2x2): ``sqrt(chi2)`` times :func:`largest_xy_std`; 95 % by default."""
    xy = np.asarray(covariance, dtype=np.float64)[:2, :2]
    return math.sqrt(chi2) * float(largest_xy_std(0.5 * (xy + xy.T)))
