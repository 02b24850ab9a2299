"""Field-name conversions: the same functions on rospy-like and rosbags (ROS 1 / ROS 2) messages."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from tests.ros.harness import ros_missing
from vlmgloc.ros.messages import (
    image_bytes_of_compressed,
    pose_of,
    quaternion_xyzw,
    scan_of_laserscan,
    split_stamp,
    stamp_seconds,
    yaw_of,
)


def test_stamps_of_both_ros_versions_and_back():
    assert stamp_seconds(NS(sec=12, nanosec=500_000_000)) == 12.5
    assert stamp_seconds(NS(secs=3, nsecs=250_000_000)) == 3.25
    assert split_stamp(12.5) == (12, 500_000_000)
    assert split_stamp(0.9999999999) == (1, 0)  # rounded nanoseconds carry into the seconds
    sec, nsec = split_stamp(98.8)
    assert stamp_seconds(NS(sec=sec, nanosec=nsec)) == pytest.approx(98.8, abs=1e-9)


def test_pose_of_pose_and_transform():
    q = quaternion_xyzw(2.5)
    quat = NS(x=q[0], y=q[1], z=q[2], w=q[3])
    np.testing.assert_allclose(pose_of(NS(position=NS(x=1.0, y=-2.0, z=0.3), orientation=quat)), [1.0, -2.0, 2.5])
    np.testing.assert_allclose(pose_of(NS(translation=NS(x=4.0, y=5.0, z=0.0), rotation=quat)), [4.0, 5.0, 2.5])


def test_laserscan_no_returns_become_none():
    msg = NS(
        angle_min=-1.0,
        angle_increment=0.5,
        range_min=0.2,
        range_max=10.0,
        ranges=np.array([0.1, 1.0, math.inf, math.nan, 10.0, 9.99], dtype=np.float32),
    )
    scan = scan_of_laserscan(msg)
    assert scan.ranges[0] is None and scan.ranges[2] is None and scan.ranges[3] is None and scan.ranges[4] is None
    assert scan.ranges[1] == 1.0 and scan.ranges[5] == pytest.approx(9.99, abs=1e-5)
    assert scan.angle_min == -1.0 and scan.angle_increment == 0.5


def test_compressed_image_bytes_only_for_jpeg_or_png():
    png = b"\x89PNG\r\n\x1a\n" + b"rest"
    assert image_bytes_of_compressed(NS(data=png)) == png
    assert (
        image_bytes_of_compressed(NS(data=np.frombuffer(b"\xff\xd8\xff\xe0xx", dtype=np.uint8)))
        == b"\xff\xd8\xff\xe0xx"
    )
    assert image_bytes_of_compressed(NS(data=b"RIFFxxxxWEBP")) is None


@pytest.mark.skipif(ros_missing() is not None, reason=f"ROS 1 is not available: {ros_missing()}")
def test_the_packed_particle_cloud_is_a_pose_array_on_the_wire():
    """The node's cloud serializes from one numpy array; a plain PoseArray reads the same poses back."""
    import io

    import rospy
    from geometry_msgs.msg import PoseArray

    from vlmgloc.ros.ros1 import packed_pose_array

    poses = np.array([[1.0, -2.0, 0.3], [4.5, 0.25, -3.0], [0.0, 0.0, np.pi]])
    cloud = packed_pose_array(rospy.Time(12, 500), "map", poses)
    cloud.header.seq = 7  # rospy sets it at publish time
    buffer = io.BytesIO()
    cloud.serialize(buffer)
    back = PoseArray().deserialize(buffer.getvalue())
    assert back.header.seq == 7 and back.header.frame_id == "map" and back.header.stamp == rospy.Time(12, 500)
    assert len(back.poses) == 3
    for pose, (x, y, yaw) in zip(back.poses, poses):
        assert (pose.position.x, pose.position.y, pose.position.z) == (x, y, 0.0)
        assert yaw_of(pose.orientation) == pytest.approx(math.remainder(yaw, 2 * math.pi), abs=1e-12)
