"""data.rosbag.sync: pose interpolation across the angle wrap and gaps, nearest stamps within a tolerance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.data.rosbag import interpolate_poses, nearest_within


def test_interpolation_takes_the_short_way_round_and_respects_gaps():
    poses, ok = interpolate_poses(
        [0.0, 1.0, 5.0],
        [[0, 0, 3.0], [1, 2, -3.0], [2, 2, -3.0]],
        [0.5, -0.01, -0.5, 1.0, 3.0, 5.02],
        tolerance_s=0.05,
        max_gap_s=2.0,
    )
    np.testing.assert_array_equal(ok, [True, True, False, True, False, True])
    np.testing.assert_allclose(poses[0, :2], [0.5, 1.0])
    assert abs(poses[0, 2]) == pytest.approx(math.pi, abs=1e-6)
    np.testing.assert_allclose(poses[1], [0.0, 0.0, 3.0])
    np.testing.assert_allclose(poses[5], [2.0, 2.0, -3.0])
    assert np.isnan(poses[2]).all()


def test_nearest_within_tolerance():
    idx = nearest_within([0.0, 1.0, 2.0], [0.04, 0.5, 0.98, 2.2, -1.0], tolerance_s=0.05)
    np.testing.assert_array_equal(idx, [0, -1, 1, -1, -1])
    np.testing.assert_array_equal(nearest_within([], [1.0], 1.0), [-1])
