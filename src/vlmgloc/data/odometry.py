"""Drifting wheel odometry synthesized from a true trajectory (Probabilistic Robotics, Table 5.6).

Logs that only hold corrected poses (the Radish "-corrected" CARMEN logs store the SLAM pose in
both pose fields) have no odometry to localize with. We rebuild it the way a robot would have
measured it: each step between consecutive true poses is split into ``rot1, trans, rot2``; each
part is perturbed with zero-mean Gaussian noise whose variance grows with the motion
(``alpha1 rot1^2 + alpha2 trans^2`` for the rotations, ``alpha3 trans^2 + alpha4 (rot1^2 + rot2^2)``
for the translation); the noisy steps are chained from ``start``. Errors therefore accumulate as
real dead reckoning does. Every draw comes from the ``rng`` passed in.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import TrajectoryError
from vlmgloc.geometry import se2_relative, wrap_angle

__all__ = ["OdometryNoise", "odometry_increments", "synthesize_odometry"]

_STILL_M = 1e-6
"""Below this translation a step is a pure rotation (no rot1 direction to speak of)."""


@dataclass(frozen=True)
class OdometryNoise:
    """Noise of the odometry motion model, as variances per squared unit of motion.

    Attributes:
        alpha1: rotation variance per rad^2 of rotation.
        alpha2: rotation variance (rad^2) per m^2 of translation.
        alpha3: translation variance per m^2 of translation.
        alpha4: translation variance (m^2) per rad^2 of rotation.
    """

    alpha1: float = 0.01
    alpha2: float = 0.0005
    alpha3: float = 0.005
    alpha4: float = 0.0001

    def __post_init__(self) -> None:
        values = (self.alpha1, self.alpha2, self.alpha3, self.alpha4)
        if not all(np.isfinite(v) and v >= 0 for v in values):
            raise TrajectoryError(f"odometry noise alphas must be finite and >= 0, got {values}")

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def odometry_increments(poses: ArrayLike) -> NDArray[np.float64]:
    """``(N-1, 3)`` steps ``rot1, trans, rot2`` between consecutive poses ``(N, 3)``.

    A step that goes backwards (its direction more than 90 degrees off the heading) is written
    with a negative ``trans`` and ``rot1`` turned by pi, so reversing does not read as two half turns.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    rel = se2_relative(poses[:-1], poses[1:])
    trans = np.hypot(rel[:, 0], rel[:, 1])
    direction = np.where(trans > _STILL_M, np.arctan2(rel[:, 1], rel[:, 0]), 0.0)
    backwards = np.abs(direction) > 0.5 * np.pi
    rot1 = wrap_angle(np.where(backwards, direction - np.pi, direction))
    trans = np.where(backwards, -trans, trans)
    rot2 = wrap_angle(rel[:, 2] - rot1)
    return np.stack([rot1, trans, rot2], axis=-1)


def synthesize_odometry(
    poses: ArrayLike,
    noise: OdometryNoise,
    rng: np.random.Generator,
    start: ArrayLike = (0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """Noisy odometry poses ``(N, 3)`` in an odometry frame whose first pose is ``start``.

    With all alphas zero the result is the true trajectory moved rigidly onto ``start``.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(poses)):
        raise TrajectoryError("cannot synthesize odometry from poses with NaN or infinite values")
    start = np.asarray(start, dtype=np.float64).reshape(3)
    if len(poses) == 0:
        return np.zeros((0, 3))
    steps = odometry_increments(poses)
    rot1, trans, rot2 = steps[:, 0], steps[:, 1], steps[:, 2]
    std_rot1 = np.sqrt(noise.alpha1 * rot1**2 + noise.alpha2 * trans**2)
    std_trans = np.sqrt(noise.alpha3 * trans**2 + noise.alpha4 * (rot1**2 + rot2**2))
    std_rot2 = np.sqrt(noise.alpha1 * rot2**2 + noise.alpha2 * trans**2)
    draws = rng.standard_normal((len(steps), 3))
    rot1 = rot1 + std_rot1 * draws[:, 0]
    trans = trans + std_trans * draws[:, 1]
    rot2 = rot2 + std_rot2 * draws[:, 2]
    heading_before = start[2] + np.concatenate([[0.0], np.cumsum(rot1 + rot2)[:-1]])
    direction = heading_before + rot1
    x = start[0] + np.concatenate([[0.0], np.cumsum(trans * np.cos(direction))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(trans * np.sin(direction))])
    theta = wrap_angle(start[2] + np.concatenate([[0.0], np.cumsum(rot1 + rot2)]))
    return np.stack([x, y, theta], axis=-1)
