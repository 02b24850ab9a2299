"""Message <-> vlmgloc conversions shared by the ROS 1 node and the bag tools.

They read and fill messages by field name only, so the same code serves rospy messages and the
ROS 1 / ROS 2 message classes of ``rosbags`` (stamps: ``secs``/``nsecs`` or ``sec``/``nanosec``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import quaternion_to_yaw, yaw_to_quaternion

__all__ = [
    "stamp_seconds",
    "split_stamp",
    "yaw_of",
    "pose_of",
    "scan_of_laserscan",
    "bad_scan_line",
    "quaternion_xyzw",
    "image_bytes_of_compressed",
]


def stamp_seconds(stamp: Any) -> float:
    """Seconds of a ROS time (``rospy.Time``, or a message stamp of either ROS version)."""
    if hasattr(stamp, "to_sec"):
        return float(stamp.to_sec())
    sec = getattr(stamp, "sec", getattr(stamp, "secs", 0))
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsecs", 0))
    return int(sec) + int(nsec) * 1e-9


def split_stamp(seconds: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of a time in seconds (nanoseconds rounded, carried into seconds)."""
    ns = int(round(seconds * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def yaw_of(orientation: Any) -> float:
    """Yaw (rad) of a ``geometry_msgs/Quaternion`` (ValueError for a zero or non-finite one: no rotation)."""
    q = np.array([orientation.x, orientation.y, orientation.z, orientation.w], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not (math.isfinite(norm) and norm > 1e-12):
        raise ValueError(f"the quaternion {q.tolist()} is not a rotation (zero or not finite)")
    return float(quaternion_to_yaw(q))


def quaternion_xyzw(yaw: float) -> NDArray[np.float64]:
    """``[x, y, z, w]`` of a rotation by ``yaw`` about z."""
    return np.asarray(yaw_to_quaternion(yaw), dtype=np.float64)


def pose_of(pose: Any) -> NDArray[np.float64]:
    """``[x, y, yaw]`` of a ``geometry_msgs/Pose`` (or a ``Transform``: translation + rotation)."""
    if hasattr(pose, "translation"):
        return np.array([pose.translation.x, pose.translation.y, yaw_of(pose.rotation)])
    return np.array([pose.position.x, pose.position.y, yaw_of(pose.orientation)])


def scan_of_laserscan(msg: Any) -> Any:
    """A ``vlmgloc.data.Scan`` from a ``sensor_msgs/LaserScan``: the bag importer's converter
    (:func:`vlmgloc.data.rosbag.decode.laserscan_to_scan`), so a live scan is checked as a recorded one is
    (ValueError naming what is wrong; inf, NaN and out-of-range = no return)."""
    from vlmgloc.data import Scan
    from vlmgloc.data.rosbag.decode import laserscan_to_scan

    return Scan(**laserscan_to_scan(msg))


def bad_scan_line(stamp: float, error: Exception) -> str:
    """The one line the node and ``localize-bag`` log when they skip a LaserScan ``scan_of_laserscan`` refused."""
    return f"skipping a scan at {stamp:.3f} s that cannot be read: {error}"


def image_bytes_of_compressed(msg: Any) -> bytes | None:
    """The JPEG/PNG bytes of a ``sensor_msgs/CompressedImage`` (None for any other format)."""
    data = bytes(np.asarray(msg.data, dtype=np.uint8)) if not isinstance(msg.data, bytes) else msg.data
    if data[:3] == b"\xff\xd8\xff" or data[:8] == b"\x89PNG\r\n\x1a\n":
        return data
    return None
