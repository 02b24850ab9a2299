"""The occupancy grid from ROS, as amcl takes it: the latched ``map`` topic or the ``static_map`` service.

The semantic map was built on one exact grid (its ``map_hash``), so a grid from ROS is only accepted
when it has the dataset map's resolution, origin and size (:func:`check_same_grid`); cells that
differ are reported, and the node localizes on the dataset's grid, the one the landmarks belong to.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vlmgloc.errors import MapError
from vlmgloc.maps.occupancy import OccupancyMap
from vlmgloc.ros.messages import yaw_of

__all__ = ["occupancy_map_of_grid", "check_same_grid", "wait_for_ros_map"]

ORIGIN_TOLERANCE_CELLS = 0.01
"""Origins closer than this many cells (and headings closer than 1e-4 rad) are the same."""


def occupancy_map_of_grid(msg: Any, source: str) -> OccupancyMap:
    """An :class:`OccupancyMap` of a ``nav_msgs/OccupancyGrid`` (row 0 = lowest y in both)."""
    info = msg.info
    width, height = int(info.width), int(info.height)
    data = np.frombuffer(msg.data, dtype=np.int8) if isinstance(msg.data, bytes) else np.asarray(msg.data)
    if width * height == 0 or data.size != width * height:
        raise MapError(f"the OccupancyGrid is {width} x {height} cells but carries {data.size} values", path=source)
    origin = info.origin
    return OccupancyMap(
        data.astype(np.int8).reshape(height, width),
        float(info.resolution),
        (float(origin.position.x), float(origin.position.y), yaw_of(origin.orientation)),
        source,
    )


def check_same_grid(received: OccupancyMap, expected: OccupancyMap) -> str | None:
    """Refuse (MapError) a grid of another resolution, origin or size than ``expected``; else None, or a
    warning when the geometry matches but cells differ."""
    problems = []
    if not math.isclose(received.resolution, expected.resolution, rel_tol=1e-6):
        problems.append(f"resolution {received.resolution:g} m (the dataset's is {expected.resolution:g} m)")
    if (received.width, received.height) != (expected.width, expected.height):
        problems.append(
            f"size {received.width} x {received.height} cells (the dataset's is {expected.width} x {expected.height})"
        )
    dx, dy = (received.origin[i] - expected.origin[i] for i in (0, 1))
    dyaw = math.remainder(received.origin[2] - expected.origin[2], math.tau)
    if math.hypot(dx, dy) > ORIGIN_TOLERANCE_CELLS * expected.resolution or abs(dyaw) > 1e-4:
        problems.append(
            "origin ({:.3f}, {:.3f}, {:.4f}) (the dataset's is ({:.3f}, {:.3f}, {:.4f}))".format(
                *received.origin, *expected.origin
            )
        )
    if problems:
        raise MapError(
            f"the map from {received.source} is not the grid the semantic map was built on: "
            + "; ".join(problems)
            + f". Serve the dataset's map ({expected.source or 'DATASET/map.yaml'}), or rebuild the dataset "
            "and its semantic map on this one",
            path=received.source,
        )
    differ = int(np.count_nonzero(received.grid != expected.grid))
    if differ:
        return (
            f"the map from {received.source} has the dataset's geometry but {differ} of {expected.grid.size} "
            "cells differ; localizing on the dataset's grid (the one the semantic map was built on)"
        )
    return None


def wait_for_ros_map(rospy: Any, source: str, topic: str, service: str, wait_s: float) -> OccupancyMap:
    """The grid from the latched ``topic`` (``source`` = topic) or the ``service`` (nav_msgs/GetMap),
    waiting up to ``wait_s`` seconds of wall time (amcl waits too: map_server may start later)."""
    from nav_msgs.msg import OccupancyGrid

    if source == "topic":
        name = rospy.resolve_name(topic)
        try:
            msg = _wait_wall(rospy, lambda left: rospy.wait_for_message(topic, OccupancyGrid, timeout=left), wait_s)
        except rospy.ROSException:
            raise MapError(
                f"no OccupancyGrid on {name} within {wait_s:g} s (is map_server running, and is the topic latched?)"
            ) from None
        return occupancy_map_of_grid(msg, f"topic {name}")
    from nav_msgs.srv import GetMap

    name = rospy.resolve_name(service)
    try:
        rospy.wait_for_service(service, timeout=wait_s)
        response = rospy.ServiceProxy(service, GetMap)()
    except (rospy.ROSException, rospy.ServiceException) as error:
        raise MapError(f"no map from the service {name} within {wait_s:g} s ({error})") from None
    return occupancy_map_of_grid(response.map, f"service {name}")


def _wait_wall(rospy: Any, wait: Any, wait_s: float) -> Any:
    """``wait(timeout)`` in slices, logging every 5 s that the node is still waiting."""
    import time

    deadline = time.monotonic() + wait_s
    while True:
        left = deadline - time.monotonic()
        try:
            return wait(min(5.0, max(left, 0.01)))
        except rospy.ROSException:
            if time.monotonic() >= deadline or rospy.is_shutdown():
                raise
            rospy.loginfo("waiting for the map (%.0f s left)", deadline - time.monotonic())
