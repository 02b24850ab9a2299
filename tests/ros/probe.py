"""A ROS 1 client in its own process for the roslaunch test (rospy allows one node per process, and the
test process may already hold one): it serves the dataset's map like map_server (latched), listens
to what the node publishes and to /tf through a tf2 listener, and takes commands on stdin.

Every event is one JSON line on stdout. Commands (one per line on stdin):
``initialpose X Y YAW`` publishes an initial pose; ``global_localization`` calls the service;
``lookup TARGET SOURCE`` looks ``SOURCE`` up in ``TARGET`` at every scan stamp seen (tf2, no waiting);
``quit``.

Run: python tests/ros/probe.py DATASET SCAN_TOPIC [--map-topic /map] [--shifted-topic T] [--service S]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from typing import Any

import numpy as np


def say(**event: Any) -> None:
    sys.stdout.write(json.dumps(event) + "\n")
    sys.stdout.flush()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("dataset")
    parser.add_argument("scan_topic")
    parser.add_argument("--map-topic", default="/map")
    parser.add_argument("--shifted-topic", help="also serve the map with its origin moved 0.5 m on this topic")
    parser.add_argument("--service", help="also serve the map as a nav_msgs/GetMap service of this name")
    args = parser.parse_args()

    import rospy
    import tf2_ros
    from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped, Quaternion
    from nav_msgs.msg import OccupancyGrid
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String
    from std_srvs.srv import Empty

    from vlmgloc.data import Dataset
    from vlmgloc.ros.messages import pose_of, quaternion_xyzw, stamp_seconds

    rospy.init_node("vlmgloc_probe", disable_signals=True)
    occupancy = Dataset.open(args.dataset).map

    def grid_of(shift_x: float) -> Any:
        grid = OccupancyGrid()
        grid.header.frame_id = "map"
        grid.info.resolution = occupancy.resolution
        grid.info.height, grid.info.width = occupancy.grid.shape
        grid.info.origin.position.x = occupancy.origin[0] + shift_x
        grid.info.origin.position.y = occupancy.origin[1]
        grid.info.origin.orientation = Quaternion(*map(float, quaternion_xyzw(occupancy.origin[2])))
        grid.data = occupancy.grid.reshape(-1).tolist()
        return grid

    def serve_map(topic: str, shift_x: float) -> Any:
        publisher = rospy.Publisher(topic, OccupancyGrid, queue_size=1, latch=True)
        publisher.publish(grid_of(shift_x))
        return publisher

    map_publishers = [serve_map(args.map_topic, 0.0)]
    if args.shifted_topic:
        map_publishers.append(serve_map(args.shifted_topic, 0.5))
    if args.service:  # like map_server's static_map
        from nav_msgs.srv import GetMap, GetMapResponse

        dataset_grid = grid_of(0.0)
        map_publishers.append(rospy.Service(args.service, GetMap, lambda _request: GetMapResponse(map=dataset_grid)))

    buffer = tf2_ros.Buffer(rospy.Duration(600.0))
    tf2_ros.TransformListener(buffer)
    scan_stamps: list[Any] = []
    lock = threading.Lock()

    def on_scan(msg: Any) -> None:
        with lock:
            scan_stamps.append(msg.header.stamp)

    def on_pose(msg: Any) -> None:
        say(
            event="amcl_pose",
            stamp=stamp_seconds(msg.header.stamp),
            frame=msg.header.frame_id,
            xyt=pose_of(msg.pose.pose).tolist(),
            cov_xx=msg.pose.covariance[0],
        )

    def on_cloud(msg: Any) -> None:
        xy = np.array([[p.position.x, p.position.y] for p in msg.poses]).reshape(-1, 2)
        std = float(xy.std(axis=0).min()) if len(xy) else 0.0
        say(
            event="particlecloud",
            stamp=stamp_seconds(msg.header.stamp),
            frame=msg.header.frame_id,
            n=len(msg.poses),
            std=std,
        )

    subscribers = [
        rospy.Subscriber(args.scan_topic, LaserScan, on_scan, queue_size=100),
        rospy.Subscriber("/amcl_pose", PoseWithCovarianceStamped, on_pose, queue_size=100),
        rospy.Subscriber("/particlecloud", PoseArray, on_cloud, queue_size=20),
        rospy.Subscriber("/vlmgloc/state", String, lambda m: say(event="state", data=m.data), queue_size=20),
        rospy.Subscriber(
            "/vlmgloc/status", String, lambda m: say(event="status", **json.loads(m.data)), queue_size=200
        ),
    ]
    initial = rospy.Publisher("/initialpose", PoseWithCovarianceStamped, queue_size=1, latch=True)
    say(event="ready", subscribers=len(subscribers), maps=len(map_publishers))
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        if words[0] == "quit":
            break
        if words[0] == "initialpose":
            x, y, yaw = map(float, words[1:4])
            msg = PoseWithCovarianceStamped()
            msg.header.frame_id = "map"
            msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
            msg.pose.pose.orientation = Quaternion(*map(float, quaternion_xyzw(yaw)))
            cov = np.zeros((6, 6))
            cov[0, 0] = cov[1, 1] = 0.05**2
            cov[5, 5] = 0.03**2
            msg.pose.covariance = cov.reshape(-1).tolist()
            initial.publish(msg)
            say(event="sent", what="initialpose")
        elif words[0] == "global_localization":
            rospy.wait_for_service("/global_localization", timeout=30.0)
            rospy.ServiceProxy("/global_localization", Empty)()
            say(event="sent", what="global_localization")
        elif words[0] == "lookup":
            target, source = words[1], words[2]
            with lock:
                stamps = list(scan_stamps)
            found = []
            for stamp in stamps:
                try:
                    transform = buffer.lookup_transform(target, source, stamp)
                except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException):
                    continue
                found.append([stamp_seconds(stamp), *pose_of(transform.transform).tolist()])
            say(event="lookup", target=target, source=source, scans=len(stamps), found=found)
    rospy.signal_shutdown("probe done")


if __name__ == "__main__":
    main()
