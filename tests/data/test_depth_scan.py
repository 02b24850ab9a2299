"""Depth image -> virtual scan: hand-worked walls, the floor and a too-high shelf left out, a pitched camera."""

import math

import numpy as np
import pytest

from vlmgloc.data.depth_scan import DepthSlice, depth_to_scan
from vlmgloc.data.rosbag.tf import OPTICAL_IN_BODY

W, H, FX, FY, CX, CY = 40, 30, 20.0, 20.0, 19.5, 14.5


def rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_level_camera_facing_a_wall():
    """A wall 2 m ahead (z-depth 2 everywhere): each bin's nearest point is 2 / cos(bearing) away."""
    depth = np.full((H, W), 2.0)
    scan, mount = depth_to_scan(
        depth,
        FX,
        FY,
        CX,
        CY,
        OPTICAL_IN_BODY,
        np.array([0.2, 0.1, 0.5]),
        DepthSlice(min_height_m=0.1, max_height_m=1.5, beams=10),
    )
    assert mount == pytest.approx((0.2, 0.1, 0.0))
    ranges = np.array([np.nan if r is None else r for r in scan["ranges"]])
    angles = scan["angle_min"] + scan["angle_increment"] * np.arange(10)
    half = math.atan(20.0 / FX)
    assert scan["angle_increment"] == pytest.approx(2 * half / 10)
    assert np.isfinite(ranges).all()
    # the nearest point of a bin is at its edge nearest the axis: range 2 / cos(|bearing| - step / 2)
    edge = np.maximum(np.abs(angles) - scan["angle_increment"] / 2, 0.0)
    np.testing.assert_allclose(ranges, 2.0 / np.cos(edge), rtol=0.03)
    assert ranges[4] == pytest.approx(2.0, rel=1e-3) and ranges[0] > ranges[2] > ranges[4]


def test_floor_and_high_points_are_left_out():
    depth = np.full((H, W), np.nan)
    depth[H - 1, :] = 1.0  # bottom row: 1 m ahead, (14.5 / 20) m below the camera at 0.5 m -> height -0.225
    depth[0, :] = 1.0  # top row: 0.725 m above the camera -> height 1.225, inside the band
    depth[1, : W // 2] = 0.5
    scan, _ = depth_to_scan(
        depth,
        FX,
        FY,
        CX,
        CY,
        OPTICAL_IN_BODY,
        np.array([0.0, 0.0, 0.5]),
        DepthSlice(min_height_m=0.1, max_height_m=1.0, beams=4),
    )
    # the top row (1.225 m) is above the band; row 1 at 0.5 m depth is at 0.5 + 13.5 / 20 * 0.5 = 0.84 m: kept.
    # Its left half (u < cx: positive bearings) fills the upper two of the four bins, the right half stays empty.
    ranges = scan["ranges"]
    assert ranges[0] is None and ranges[1] is None
    assert ranges[2] == pytest.approx(0.5, rel=0.01) and ranges[3] > 0.5


def test_pitched_camera_sees_the_floor_only_outside_the_band():
    """A camera 1 m up pitched 30 deg down: a floor point seen along the axis is 1 / tan(30 deg) ahead, but at
    height 0: excluded; raising the band's floor to -0.1 keeps it at the right planar distance."""
    rotation = rot_y(math.radians(30)) @ OPTICAL_IN_BODY
    axis_depth = 1.0 / math.sin(math.radians(30))
    depth = np.full((H, W), np.nan)
    depth[int(CY), int(round(CX))] = axis_depth
    translation = np.array([0.0, 0.0, 1.0])
    scan, mount = depth_to_scan(depth, FX, FY, CX, CY, rotation, translation, DepthSlice(beams=3))
    assert all(r is None for r in scan["ranges"]) and mount[2] == pytest.approx(0.0)
    scan, _ = depth_to_scan(depth, FX, FY, CX, CY, rotation, translation, DepthSlice(min_height_m=-0.1, beams=3))
    hit = [r for r in scan["ranges"] if r is not None]
    assert hit == pytest.approx([1.0 / math.tan(math.radians(30))], rel=0.02)


def test_bad_slices_are_refused():
    with pytest.raises(ValueError, match="min_height < max_height"):
        depth_to_scan(np.ones((2, 2)), 1, 1, 1, 1, OPTICAL_IN_BODY, np.zeros(3), DepthSlice(1.0, 0.5))
    with pytest.raises(ValueError, match="2-D"):
        depth_to_scan(np.ones(3), 1, 1, 1, 1, OPTICAL_IN_BODY, np.zeros(3))
