"""Checks of the live core's inputs that are finite but physically impossible (the odometry's own are in
``vlmgloc.live.odometry_buffer``)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import LocalizationError
from vlmgloc.maps import OccupancyMap

__all__ = ["check_initial_covariance"]


def check_initial_covariance(covariance: NDArray[np.float64], occupancy_map: OccupancyMap) -> None:
    """Refuse an initial pose covariance whose position variance exceeds the map's diagonal squared.

    Such a cloud is not "around" a pose (``1e300`` put particles ~1e148 m away): the way to say "I do
    not know where the robot is" is global localization.
    """
    width, height = occupancy_map.size_m
    limit = math.hypot(width, height) ** 2
    variance = float(max(covariance[0, 0], covariance[1, 1]))
    if not variance <= limit:
        raise LocalizationError(
            f"initial pose covariance has a position variance of {variance:.3g} m^2, more than the map's "
            f"diagonal squared ({limit:.3g} m^2): give the pose's own uncertainty, or use global localization"
        )
