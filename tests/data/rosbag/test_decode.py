"""data.rosbag.decode: raw images with row padding, byte order and grey, depth in mm, point-cloud slices."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from tests.data.rosbag.bags import Msgs  # noqa: E402
from vlmgloc.data.rosbag import CloudSlice, decode_depth, decode_image, pointcloud_to_scan  # noqa: E402


def test_image_decoders_handle_padding_byte_order_and_grey():
    m = Msgs(ros1=False)
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    np.testing.assert_array_equal(decode_image(m.image(0.0, grey, "mono8", step_pad=3)), grey)
    rgba = np.random.default_rng(0).integers(0, 255, (3, 4, 4), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(m.image(0.0, rgba, "bgra8")), rgba[..., 2::-1])
    mm = np.array([[0, 1500], [65535, 20]], dtype=np.uint16)
    depth = decode_depth(m.image(0.0, mm, "16UC1", bigendian=True))
    assert np.isnan(depth[0, 0]) and depth[0, 1] == pytest.approx(1.5) and depth[1, 1] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="bytes do not hold"):
        bad = m.image(0.0, grey, "mono8")
        bad.height = 10
        decode_image(bad)


def test_point_cloud_slice_without_points_in_band():
    m = Msgs(ros1=False)
    scan = pointcloud_to_scan(
        m.cloud(0.0, np.array([[1.0, 0.0, 1.0], [np.nan, 0.0, 0.0], [0.1, 0.0, 0.0]])), CloudSlice(beams=4)
    )
    assert scan["ranges"] == [None, None, None, None]
    assert scan["angle_min"] == pytest.approx(-3 * math.pi / 4)
