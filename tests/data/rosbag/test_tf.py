"""The tf tree: paths through siblings, inverse links, interpolated dynamic links, optical frames."""

import math

import numpy as np
import pytest

from vlmgloc.data.rosbag.tf import OPTICAL_IN_BODY, TfTree, Transform, quaternion_matrix


def planar(x, y, yaw, z=0.0):
    c, s = math.cos(yaw), math.sin(yaw)
    return Transform(np.array([x, y, z]), np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]))


def test_sibling_path_goes_up_then_down():
    tree = TfTree()
    tree.add("base_footprint", "base_link", planar(0.0, 0.0, 0.0, z=0.01))
    tree.add("/base_footprint", "base_scan", planar(-0.03, 0.0, math.pi / 2, z=0.17))
    assert tree.path("base_link", "base_scan") == [
        ("base_footprint", "base_link", False),
        ("base_footprint", "base_scan", True),
    ]
    scan = tree.rest_transform("base_link", "base_scan")
    assert scan.planar() == pytest.approx((-0.03, 0.0, math.pi / 2))
    assert scan.translation[2] == pytest.approx(0.16)
    assert tree.path("base_link", "camera") is None


def test_dynamic_links_are_interpolated_and_composed():
    tree = TfTree()
    tree.add("map", "odom", planar(1.0, 0.0, math.pi / 2), t=0.0)
    tree.add("map", "odom", planar(1.0, 0.0, math.pi / 2), t=2.0)
    tree.add("odom", "base_link", planar(0.0, 0.0, 0.0), t=0.0)
    tree.add("odom", "base_link", planar(2.0, 0.0, 0.0), t=2.0)
    poses, ok = tree.planar_poses("map", "base_link", np.array([1.0, 5.0]), tolerance_s=0.1, max_gap_s=10.0)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(poses[0], [1.0, 1.0, math.pi / 2], atol=1e-12)
    back, _ = tree.planar_poses("base_link", "map", np.array([1.0]), 0.1, 10.0)
    np.testing.assert_allclose(back[0], [-1.0, 1.0, -math.pi / 2], atol=1e-12)
    with pytest.raises(KeyError, match="no chain from 'map' to 'laser'"):
        tree.planar_poses("map", "laser", np.array([1.0]), 0.1, 10.0)


def test_ros_optical_quaternion_is_the_optical_rotation():
    np.testing.assert_allclose(quaternion_matrix((-0.5, 0.5, -0.5, 0.5)), OPTICAL_IN_BODY, atol=1e-12)
    np.testing.assert_allclose(quaternion_matrix((0, 0, 0, 0)), np.eye(3))
    camera = Transform(np.array([0.1, 0.0, 0.3]), OPTICAL_IN_BODY)
    assert camera.planar(forward_axis=2) == pytest.approx((0.1, 0.0, 0.0))
