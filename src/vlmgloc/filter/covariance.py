"""The one covariance the localizers claim for their pose (what ROS, Foxglove and the metrics read).

Every consumer (the live core's ``LivePose``, a step's ``StepRecord``, the ROS pose, states.jsonl)
takes ``Estimate.covariance``, which the filter computes here once per step.

It is the weighted second moment of the particles about the reported pose, over the particles of
the dominant mode *and* of every competing mode: while another mode holds weight the pose may be
there, and the covariance says so (two equally weighted modes ``d`` apart give a standard deviation
of about ``0.7 d`` along the line joining them). A floor (``estimate.covariance_floor_xy_m``,
``covariance_floor_theta_rad``) stands for what the particles cannot see: map and odometry errors
shared by the whole cloud. While the map holds look-alike places the cloud does not
(:mod:`vlmgloc.filter.lookalike`), :func:`with_lookalikes` spans them too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import angle_diff

__all__ = ["mode_covariance", "with_lookalikes"]


def mode_covariance(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    center: NDArray[np.float64],
    radius_m: float,
    competitors: NDArray[np.float64] | None = None,
    floor_xy_m: float = 0.0,
    floor_theta_rad: float = 0.0,
) -> NDArray[np.float64] | None:
    """Weighted 3x3 second moment over ``(x, y, theta)`` about ``center`` of the particles within
    ``radius_m`` and pi/4 of ``center`` or of one of the ``competitors`` ((K, >=3) mode poses).

    Heading deviations are taken around ``center``'s heading (wrapped), so a mode across +-pi is
    not torn apart; the moment is scaled by ``n / (n - 1)`` for the effective sample size ``n``, and
    ``floor_xy_m**2`` / ``floor_theta_rad**2`` are added to the diagonal. None when no particle (or
    no weight) is near.
    """
    poses = np.asarray(poses, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    centers = [np.asarray(center, dtype=np.float64)]
    if competitors is not None:
        centers += [np.asarray(c, dtype=np.float64) for c in competitors]
    near = np.zeros(len(poses), dtype=bool)
    for c in centers:
        near |= (np.hypot(poses[:, 0] - c[0], poses[:, 1] - c[1]) <= radius_m) & (
            np.abs(angle_diff(poses[:, 2], c[2])) <= np.pi / 4
        )
    w = weights[near]
    total = float(w.sum())
    if not near.any() or not total > 0.0:
        return None
    w = w / total
    dev = np.column_stack(
        [poses[near, 0] - center[0], poses[near, 1] - center[1], angle_diff(poses[near, 2], center[2])]
    )
    cov = (dev * w[:, None]).T @ dev
    effective = 1.0 / float(np.sum(w * w))
    if effective > 1.0:
        cov *= effective / (effective - 1.0)
    cov += np.diag([floor_xy_m**2, floor_xy_m**2, floor_theta_rad**2])
    return 0.5 * (cov + cov.T)


def with_lookalikes(
    covariance: NDArray[np.float64], center: NDArray[np.float64], places: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``covariance`` about ``center`` widened by K look-alike places ((K, 3)), each taken as likely as the
    mode (they explain the scan as well and the semantics do not rule them out): the second moment of the
    mixture about ``center``, ``C + sum_k d_k d_k^T / (K + 1)`` with ``d_k`` the place's offset (heading
    wrapped). Two places ``d`` apart give a standard deviation of about ``0.7 d`` along the line joining them,
    as two equally weighted modes of the cloud do."""
    places = np.asarray(places, dtype=np.float64).reshape(-1, 3)
    center = np.asarray(center, dtype=np.float64)
    if not len(places):
        return np.asarray(covariance, dtype=np.float64)
    dev = np.column_stack([places[:, 0] - center[0], places[:, 1] - center[1], angle_diff(places[:, 2], center[2])])
    cov = np.asarray(covariance, dtype=np.float64) + dev.T @ dev / (len(places) + 1)
    return 0.5 * (cov + cov.T)
