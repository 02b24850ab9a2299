"""The tf tree of a bag: 3-D rigid transforms, paths between frames, sensor mounts and planar pose streams.

Pure numpy; the importer fills a :class:`TfTree` from ``/tf`` and ``/tf_static`` and asks it for
``odom -> base_link`` (odometry), ``map -> base_link`` (ground truth) and ``base_link -> laser`` /
``base_link -> camera`` (extrinsics). Each child frame has one parent, as in ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.rosbag.sync import interpolate_poses
from vlmgloc.geometry import se2_compose, se2_inverse

__all__ = ["Transform", "TfTree", "quaternion_matrix", "OPTICAL_IN_BODY"]

OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation of a camera optical frame (z forward, x right, y down) in its body frame (x forward, z up)."""


def quaternion_matrix(q: tuple[float, float, float, float] | NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation matrix of a quaternion ``(x, y, z, w)`` (normalized first; a zero quaternion is identity)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0 or not math.isfinite(n):
        return np.eye(3)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class Transform:
    """A rigid transform: ``p_parent = rotation @ p_child + translation``."""

    translation: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    rotation: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))

    @classmethod
    def from_msg(cls, transform: Any) -> Transform:
        """From a ``geometry_msgs/Transform`` (a deserialized rosbags message)."""
        t, q = transform.translation, transform.rotation
        return cls(np.array([float(t.x), float(t.y), float(t.z)]), quaternion_matrix((q.x, q.y, q.z, q.w)))

    def compose(self, other: Transform) -> Transform:
        """``self * other``: ``other`` expressed in ``self``'s parent frame."""
        return Transform(self.rotation @ other.translation + self.translation, self.rotation @ other.rotation)

    def inverse(self) -> Transform:
        return Transform(-self.rotation.T @ self.translation, self.rotation.T)

    def planar(self, forward_axis: int = 0) -> tuple[float, float, float]:
        """``(x, y, yaw)`` with yaw the heading of the child's ``forward_axis`` (0 = x, 2 = z for optical frames)."""
        axis = self.rotation[:, forward_axis]
        return float(self.translation[0]), float(self.translation[1]), math.atan2(axis[1], axis[0])

    def roll_pitch_yaw(self) -> tuple[float, float, float]:
        """ZYX Euler angles of the rotation."""
        r = self.rotation
        pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def strip_frame(frame: str) -> str:
    """tf frame ids compare without a leading slash (ROS1 ``/base_link`` = ``base_link``)."""
    return str(frame).lstrip("/")


class TfTree:
    """Static and time-stamped transforms ``parent -> child`` collected from a bag."""

    def __init__(self) -> None:
        self.static: dict[tuple[str, str], Transform] = {}
        self.dynamic: dict[tuple[str, str], list[tuple[float, Transform]]] = {}
        self._parent: dict[str, str] = {}

    def add(self, parent: str, child: str, transform: Transform, t: float | None = None) -> None:
        """Add one transform; ``t`` None marks it static (``/tf_static``)."""
        parent, child = strip_frame(parent), strip_frame(child)
        if not parent or not child or parent == child:
            return
        self._parent.setdefault(child, parent)
        if t is None:
            self.static[(parent, child)] = transform
        else:
            self.dynamic.setdefault((parent, child), []).append((float(t), transform))

    @property
    def frames(self) -> set[str]:
        return set(self._parent) | set(self._parent.values())

    def has(self, frame: str) -> bool:
        return strip_frame(frame) in self.frames

    def parent_of(self, frame: str) -> str | None:
        return self._parent.get(strip_frame(frame))

    def path(self, source: str, target: str) -> list[tuple[str, str, bool]] | None:
        """Edges ``(parent, child, forward)`` leading from ``source`` to ``target``; None if not connected.

        ``forward`` edges go down the tree (parent -> child), the others up (child -> parent).
        """
        source, target = strip_frame(source), strip_frame(target)
        up_source = self._ancestors(source)
        up_target = self._ancestors(target)
        common = next((f for f in up_source if f in set(up_target)), None)
        if common is None:
            return None
        edges: list[tuple[str, str, bool]] = []
        for frame in up_source[: up_source.index(common)]:
            edges.append((self._parent[frame], frame, False))
        down = up_target[: up_target.index(common)]
        for frame in reversed(down):
            edges.append((self._parent[frame], frame, True))
        return edges

    def _ancestors(self, frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in self._parent:
            parent = self._parent[chain[-1]]
            if parent in seen:
                break
            chain.append(parent)
            seen.add(parent)
        return chain

    def describe(self) -> str:
        return ", ".join(sorted(self.frames)) or "none"

    def is_static(self, source: str, target: str) -> bool:
        edges = self.path(source, target) or []
        return all((p, c) in self.static for p, c, _ in edges)

    def rest_transform(self, source: str, target: str) -> Transform | None:
        """``target`` in ``source`` from static links (dynamic links: their first sample); None if not connected."""
        edges = self.path(source, target)
        if edges is None:
            return None
        out = Transform()
        for parent, child, forward in edges:
            link = self.static.get((parent, child))
            if link is None:
                link = min(self.dynamic[(parent, child)], key=lambda s: s[0])[1]
            out = out.compose(link if forward else link.inverse())
        return out

    def planar_poses(
        self, source: str, target: str, times: NDArray[np.float64], tolerance_s: float, max_gap_s: float
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """SE(2) pose of ``target`` in ``source`` at each time (dynamic links interpolated); raises KeyError
        naming the two frames when the tree does not connect them."""
        edges = self.path(source, target)
        if edges is None:
            raise KeyError(
                f"tf has no chain from '{strip_frame(source)}' to '{strip_frame(target)}' "
                f"(frames in the bag: {self.describe()})"
            )
        times = np.asarray(times, dtype=np.float64)
        poses = np.zeros((len(times), 3))
        valid = np.ones(len(times), dtype=bool)
        for parent, child, forward in edges:
            if (parent, child) in self.static:
                link = np.broadcast_to(np.asarray(self.static[(parent, child)].planar()), (len(times), 3))
                link_ok = np.ones(len(times), dtype=bool)
            else:
                samples = sorted(self.dynamic[(parent, child)], key=lambda s: s[0])
                t_link = np.array([s[0] for s in samples])
                p_link = np.array([s[1].planar() for s in samples])
                keep = np.concatenate([[True], np.diff(t_link) > 0])
                link, link_ok = interpolate_poses(t_link[keep], p_link[keep], times, tolerance_s, max_gap_s)
            link = np.where(link_ok[:, None], link, 0.0)
            valid &= link_ok
            poses = se2_compose(poses, link if forward else se2_inverse(link))
        poses[~valid] = np.nan
        return poses, valid
