"""What the live core hands out: :class:`LivePose` per scan, its states, and its settings (:class:`LiveParams`).

Poses are ``[x, y, theta]`` (m, m, rad); covariances are 3x3 over ``(x, y, theta)``, with the ROS
6x6 row-major layout (``x, y, z, roll, pitch, yaw``) available for ``PoseWithCovariance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from vlmgloc.categories import Method
from vlmgloc.errors import ConfigError

__all__ = ["LiveState", "LivePose", "LiveObserver", "LiveParams", "covariance_6x6", "covariance_3x3"]


class LiveState(StrEnum):
    """Where the live localizer stands.

    ``searching``: no converged estimate since start, ``relocalize`` or a new initial pose.
    ``converged``: the dominant mode is tight (``estimate.converged_spread_m``) and holds the weight.
    ``lost``: it was converged, but has not been for ``lost_after_updates`` filter updates.
    ``recovering``: the filter re-injected particles away from a failing mode (``recovery.enabled``)
    and has not converged since.
    """

    searching = "searching"
    converged = "converged"
    lost = "lost"
    recovering = "recovering"


_ROS_INDEX = (0, 1, 5)  # x, y, yaw rows/columns of the ROS 6x6 pose covariance


def covariance_6x6(cov: NDArray[np.float64]) -> list[float]:
    """A 3x3 ``(x, y, theta)`` covariance as the 36 row-major floats of a ROS ``PoseWithCovariance``.

    z, roll and pitch are not estimated: their variances are a large 1e9 (what robot_localization
    and rviz read as "unknown"), their correlations zero.
    """
    out = np.zeros((6, 6))
    out[2, 2] = out[3, 3] = out[4, 4] = 1e9
    for i, a in enumerate(_ROS_INDEX):
        for j, b in enumerate(_ROS_INDEX):
            out[a, b] = cov[i, j]
    return [float(v) for v in out.reshape(-1)]


def covariance_3x3(values: ArrayLike) -> NDArray[np.float64]:
    """A ``(x, y, theta)`` covariance from 9 or 36 floats (ROS layout) or a 3x3 / 6x6 array."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 36:
        arr = arr.reshape(6, 6)[np.ix_(_ROS_INDEX, _ROS_INDEX)]
    elif arr.size == 9:
        arr = arr.reshape(3, 3)
    else:
        raise ConfigError(f"a pose covariance has 9 (3x3) or 36 (ROS 6x6) entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError("the pose covariance holds NaN or infinite values")
    return 0.5 * (arr + arr.T)


@dataclass(frozen=True)
class LivePose:
    """The localizer's answer at one scan.

    Attributes:
        stamp: the scan's time (s) this answer is for.
        pose: ``[x, y, theta]`` of the base in the map frame (the dominant mode), or None.
        covariance: 3x3 covariance of the mode's particles over ``(x, y, theta)``, or None.
        state: a :class:`LiveState`.
        map_to_odom: the ``map -> odom`` transform ``[x, y, theta]`` that places the odometry frame so
            that ``odom -> base`` lands the base on ``pose`` (the last good one while not converged;
            None before the first).
        odom: the odometry pose of the base at ``stamp`` (interpolated).
        mode_weight: share of the particle weight in the dominant mode.
        spread_m: RMS spread of that mode (inf without a mode).
        n_particles: particles in the filter.
        updated: True when this scan ran a filter step (False: below update_min_d/update_min_a; the
            pose is then the last step's carried along by the odometry since).
        scene_text: the scene string of the last semantic observation applied ("" before any).
        withheld: why ``state`` is not ``converged``: the first check of the last filter step that said no
            (``vlmgloc.filter.mcl.WITHHELD_REASONS``: ``scan_fit``, ``confirming``, ``lookalike``, ...), or
            ``recovered`` (that step re-injected particles); None while converged or before a step.
        semantic_applied: True when a semantic observation was applied in this step.
        semantic_delay_s: for that observation, scan stamp minus image capture stamp.
        filter_s / total_s: seconds spent in the filter step / in the whole scan callback.
    """

    stamp: float
    pose: NDArray[np.float64] | None
    covariance: NDArray[np.float64] | None
    state: LiveState
    map_to_odom: NDArray[np.float64] | None
    odom: NDArray[np.float64]
    mode_weight: float
    spread_m: float
    n_particles: int
    updated: bool
    scene_text: str = ""
    withheld: str | None = None
    semantic_applied: bool = False
    semantic_delay_s: float = math.nan
    filter_s: float = 0.0
    total_s: float = 0.0

    @property
    def converged(self) -> bool:
        return self.state is LiveState.converged

    def covariance_6x6(self) -> list[float] | None:
        """The covariance in the ROS 6x6 layout (None without one)."""
        return None if self.covariance is None else covariance_6x6(self.covariance)


class LiveObserver(Protocol):
    """What watches a live run (a viewer, a recorder): the inputs a driver hands the core, and its answers.

    A driver (the ROS node, ``localize-bag``) adds the observer with ``LiveLocalizer.add_observer``, so it
    is called with every :class:`LivePose`, and calls :meth:`on_scan` / :meth:`on_image` with each scan
    and camera image as it arrives, before the core gets it (the core does not pass its inputs on).
    """

    def on_scan(self, stamp: float, scan: Any, /) -> None:
        """The scan (a ``vlmgloc.data.Scan``) taken at ``stamp``."""

    def on_image(self, stamp: float, image: bytes, /) -> None:
        """The encoded camera image (JPEG / PNG bytes) captured at ``stamp``."""

    def __call__(self, pose: LivePose, /) -> None:
        """The core's answer at one scan."""


class LiveParams(BaseModel):
    """Settings of the live loop (the filter's own settings stay in ``vlmgloc.config.Config``).

    Names follow nav2_amcl where they mean the same thing (see ``docs/robot.md``).
    """

    model_config = ConfigDict(extra="forbid")

    method: Method = Method.VLMGLOC
    update_min_d: float | None = Field(
        None,
        ge=0.0,
        description="a scan runs a filter step after this much travel (m) since the last step "
        "(None: the config's gate for the method, gate.update_min_d or gate.amcl_update_min_d)",
    )
    update_min_a: float | None = Field(
        None, ge=0.0, description="or after this much rotation (rad) (None: the config's)"
    )
    odom_tolerance_s: float = Field(0.25, ge=0.0, description="a scan may be this much newer than the newest odometry")
    odom_buffer_s: float = Field(30.0, gt=0.0, description="odometry history kept for interpolation")
    vlm_period_s: float = Field(1.0, ge=0.0, description="at most one image to the VLM per this many seconds")
    vlm_max_in_flight: int = Field(1, ge=1, description="VLM requests running at once (threaded mode)")
    vlm_max_age_s: float = Field(10.0, gt=0.0, description="answers about images older than this are dropped")
    vlm_latency_s: float = Field(0.0, ge=0.0, description="bag time: an answer is applied this long after capture")
    lost_after_updates: int = Field(
        1,
        ge=1,
        description="converged -> lost after this many unconverged updates (1: the state is the filter's own claim; more holds converged after the filter withdrew it)",
    )
    seed: int = Field(0, description="seed of the particle filter's generator (LiveLocalizer's seed= wins)")
