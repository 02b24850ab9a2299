"""Which topic holds what: the roles of a bag import, their message types, and auto-detection by type.

A role left ``None`` is detected from the bag's topics by message type; ``"none"`` switches it off.
Detection never guesses between equals: two candidates for one role is an error that lists them.
"""

from __future__ import annotations

import posixpath
from collections.abc import Mapping
from dataclasses import dataclass, replace

__all__ = ["BagTopics", "ACCEPTED", "OFF", "detect_topics", "TopicDetectionError"]

OFF = "none"
"""A topic value that switches a role off (no auto-detection)."""

ACCEPTED: dict[str, tuple[str, ...]] = {
    "image": ("sensor_msgs/Image", "sensor_msgs/CompressedImage"),
    "depth": ("sensor_msgs/Image", "sensor_msgs/CompressedImage"),
    "camera_info": ("sensor_msgs/CameraInfo",),
    "odom": ("nav_msgs/Odometry", "tf2_msgs/TFMessage"),
    "scan": ("sensor_msgs/LaserScan",),
    "pointcloud": ("sensor_msgs/PointCloud2",),
    "gt": ("geometry_msgs/PoseStamped", "geometry_msgs/PoseWithCovarianceStamped", "nav_msgs/Odometry"),
}
"""Message types (ROS1 spelling) each role reads."""

ROLES = ("image", "depth", "camera_info", "odom", "scan", "pointcloud", "gt")


class TopicDetectionError(ValueError):
    """Two or more topics fit a role, or none fits a required one."""


@dataclass(frozen=True)
class BagTopics:
    """Which topics hold what (``None``: detect by type; ``"none"``: not used).

    ``gt`` (a reference pose topic) is never detected: give it to use it. ``base_frame`` None takes the
    odometry messages' ``child_frame_id`` (``base_link`` with tf odometry).
    """

    image: str | None = None
    depth: str | None = None
    camera_info: str | None = None
    odom: str | None = None
    scan: str | None = None
    pointcloud: str | None = None
    gt: str | None = OFF
    odom_frame: str = "odom"
    base_frame: str | None = None

    def used(self) -> dict[str, str]:
        """Role -> topic of the roles in use."""
        return {role: getattr(self, role) for role in ROLES if getattr(self, role) not in (None, OFF)}


def _base(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def _is_depth_name(topic: str) -> bool:
    return "depth" in topic.lower()


def _one(role: str, candidates: list[str], flag: str) -> str | None:
    if len(candidates) > 1:
        raise TopicDetectionError(
            f"several topics could be the {role}: {', '.join(sorted(candidates))}; "
            f"choose one with {flag} (or '{flag} none')"
        )
    return candidates[0] if candidates else None


def _namespace(topic: str) -> str:
    """``/camera/color/image_raw/compressed`` -> ``/camera/color`` (where its camera_info lives)."""
    parts = [p for p in topic.split("/") if p]
    while parts and (parts[-1] in ("compressed", "compressedDepth", "theora") or parts[-1].startswith("image")):
        parts.pop()
    return "/" + "/".join(parts)


def camera_info_for(image_topic: str, infos: list[str]) -> str | None:
    """The camera-info topic in the image topic's namespace (the longest matching one), if any."""
    namespace = _namespace(image_topic)
    matching = [t for t in infos if namespace.startswith(posixpath.dirname(t) or "/")]
    matching.sort(key=lambda t: -len(posixpath.dirname(t)))
    if len(matching) > 1 and posixpath.dirname(matching[0]) == posixpath.dirname(matching[1]):
        return None
    return matching[0] if matching else None


def detect_topics(types: Mapping[str, str], requested: BagTopics) -> BagTopics:
    """Fill the ``None`` roles of ``requested`` from ``types`` (topic -> message type); ``"none"`` becomes None.

    Images are the image topics without "depth" in their name, depth the ones with it; odometry is the one
    ``nav_msgs/Odometry`` topic, else ``/tf``; a point cloud is only taken when there is no laser scan.
    """
    by_type: dict[str, list[str]] = {}
    for topic, msgtype in types.items():
        by_type.setdefault(_base(msgtype), []).append(topic)
    images = by_type.get("sensor_msgs/Image", []) + by_type.get("sensor_msgs/CompressedImage", [])
    chosen: dict[str, str | None] = {}
    for role in ROLES:
        value = getattr(requested, role)
        chosen[role] = None if value == OFF else value
    flags = {role: f"--{role.replace('_', '-')}-topic" for role in ROLES}
    if requested.image is None:
        chosen["image"] = _one("image", [t for t in images if not _is_depth_name(t)], flags["image"])
    if requested.depth is None:
        chosen["depth"] = _one("depth image", [t for t in images if _is_depth_name(t)], flags["depth"])
    if requested.odom is None:
        odometry = by_type.get("nav_msgs/Odometry", [])
        if chosen["gt"] is not None:
            odometry = [t for t in odometry if t != chosen["gt"]]
        tf = [t for t in by_type.get("tf2_msgs/TFMessage", []) if t.lstrip("/") == "tf"]
        chosen["odom"] = _one("odometry", odometry, flags["odom"]) or (tf[0] if tf else None)
    if requested.scan is None and requested.pointcloud in (None, OFF):
        chosen["scan"] = _one("laser scan", by_type.get("sensor_msgs/LaserScan", []), flags["scan"])
    if requested.pointcloud is None and chosen["scan"] is None:
        chosen["pointcloud"] = _one("point cloud", by_type.get("sensor_msgs/PointCloud2", []), flags["pointcloud"])
    if requested.camera_info is None and chosen["image"] is not None:
        infos = by_type.get("sensor_msgs/CameraInfo", [])
        chosen["camera_info"] = camera_info_for(chosen["image"], infos) or _one(
            "camera info", infos, flags["camera_info"]
        )
    elif requested.camera_info is None and chosen["depth"] is not None:
        infos = by_type.get("sensor_msgs/CameraInfo", [])
        chosen["camera_info"] = camera_info_for(chosen["depth"], infos) or _one(
            "camera info", infos, flags["camera_info"]
        )
    return replace(
        requested,
        image=chosen["image"],
        depth=chosen["depth"],
        camera_info=chosen["camera_info"],
        odom=chosen["odom"],
        scan=chosen["scan"],
        pointcloud=chosen["pointcloud"],
        gt=chosen["gt"],
    )
