"""The one covariance the localizers claim for their pose (what ROS, Foxglove and the metrics read).

Every consumer (the live core's ``LivePose``, a step's ``StepRecord``, the ROS pose, states.jsonl)
takes ``Estimate.covariance``, which the filter computes here once per step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import angle_diff

__all__ = ["mode_covariance"]


def mode_covariance(
    poses: NDArray[np.float64], weights: NDArray[np.float64], center: NDArray[np.float64], radius_m: float
) -> NDArray[np.float64] | None:
    """Weighted 3x3 covariance over ``(x, y, theta)`` of the particles within ``radius_m`` and pi/4 of ``center``.

    Heading deviations are taken around ``center``'s heading (wrapped), so a mode across +-pi is
    not torn apart; the covariance is unbiased for the effective sample size. None when no
    particle (or no weight) is near.
    """
    poses = np.asarray(poses, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    near = np.hypot(poses[:, 0] - center[0], poses[:, 1] - center[1]) <= radius_m
    dtheta = angle_diff(poses[:, 2], center[2])
    near &= np.abs(dtheta) <= np.pi / 4
    w = weights[near]
    total = float(w.sum())
    if not near.any() or not total > 0.0:
        return None
    w = w / total
    dev = np.column_stack([poses[near, 0], poses[near, 1], center[2] + dtheta[near]])
    mean = w @ dev
    dev -= mean
    cov = (dev * w[:, None]).T @ dev
    effective = 1.0 / float(np.sum(w * w))
    if effective > 1.0:
        cov *= effective / (effective - 1.0)
    return 0.5 * (cov + cov.T)
