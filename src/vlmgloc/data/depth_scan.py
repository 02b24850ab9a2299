"""A depth image -> a virtual planar scan (the paper's grocery robot derives its range model from depth).

Every valid pixel is back-projected with the pinhole intrinsics, moved into the robot (base) frame by
the camera's mount (full 3-D rotation, so a pitched camera is handled), kept when its height above the
base frame lies in ``[min_height_m, max_height_m]`` (the floor and what is above the robot drop out),
and binned by bearing around the camera's planar position; each bin keeps its nearest point (the
per-column minimum of a level camera). The scan's angles are relative to the camera's planar heading,
and its ``mount`` is the camera's planar pose in the robot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["DepthSlice", "depth_to_scan"]


@dataclass(frozen=True)
class DepthSlice:
    """Which depth pixels make the virtual scan.

    Attributes:
        min_height_m, max_height_m: height band above the base frame's origin.
        beams: bearing bins over the camera's horizontal field of view (None: one per 4 image columns).
        range_min_m, range_max_m: planar distances outside ``[range_min_m, range_max_m)`` are ignored.
    """

    min_height_m: float = 0.10
    max_height_m: float = 1.50
    beams: int | None = None
    range_min_m: float = 0.2
    range_max_m: float = 8.0

    def check(self) -> None:
        if not (self.max_height_m > self.min_height_m and self.range_max_m > self.range_min_m >= 0.0):
            raise ValueError(f"depth slice needs min_height < max_height and 0 <= range_min < range_max, got {self}")
        if self.beams is not None and self.beams < 1:
            raise ValueError(f"depth slice needs at least one beam, got {self.beams}")


def depth_to_scan(
    depth_m: NDArray[np.floating],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    rotation: NDArray[np.float64],
    translation: NDArray[np.float64],
    config: DepthSlice = DepthSlice(),
) -> tuple[dict[str, Any], tuple[float, float, float]]:
    """``(scan, mount)`` of one depth image (metres along the optical axis, NaN/<= 0 invalid).

    Args:
        depth_m: (H, W) z-depth image.
        fx, fy, cx, cy: pinhole intrinsics of the depth image (pixels).
        rotation, translation: the optical frame (z forward, x right, y down) in the base frame.
        config: height band, bins and range limits.

    Returns:
        a contract scan dict (``ranges`` with ``None`` for empty bins) and the camera's planar pose
        ``(x, y, yaw)`` in the base frame, which the scan's angles are relative to.
    """
    config.check()
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"depth image must be a non-empty 2-D array, got shape {depth.shape}")
    height, width = depth.shape
    rotation = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    translation = np.asarray(translation, dtype=np.float64).reshape(3)
    forward = rotation[:, 2]
    yaw = math.atan2(forward[1], forward[0])
    half_fov = math.atan(max(cx + 0.5, width - cx - 0.5) / fx)
    beams = config.beams or max(1, width // 4)
    step = 2.0 * half_fov / beams
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0.0))
    z = depth[rows, cols]
    optical = np.stack([(cols - cx) / fx * z, (rows - cy) / fy * z, z])
    base = rotation @ optical + translation[:, None]
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = base[0] - translation[0], base[1] - translation[1]
    along, left = c * dx + s * dy, -s * dx + c * dy
    planar = np.hypot(along, left)
    bearing = np.arctan2(left, along)
    keep = (
        (base[2] >= config.min_height_m)
        & (base[2] <= config.max_height_m)
        & (planar >= config.range_min_m)
        & (planar < config.range_max_m)
        & (np.abs(bearing) < half_fov)
    )
    bins = np.clip(np.floor((bearing[keep] + half_fov) / step).astype(np.int64), 0, beams - 1)
    nearest = np.full(beams, np.inf)
    np.minimum.at(nearest, bins, planar[keep])
    scan = {
        "angle_min": -half_fov + 0.5 * step,
        "angle_increment": step,
        "range_min": config.range_min_m,
        "range_max": config.range_max_m,
        "ranges": [float(r) if math.isfinite(r) else None for r in nearest],
    }
    return scan, (float(translation[0]), float(translation[1]), yaw)
