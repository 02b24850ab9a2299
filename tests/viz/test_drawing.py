"""The pure helpers shared by the viewers: known answers worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.maps import OccupancyMap
from vlmgloc.viz.drawing import (
    FREE_RGBA,
    OCCUPIED_RGBA,
    UNKNOWN_RGBA,
    covariance_ellipse,
    display_subset,
    occupancy_rgba,
    scan_in_map,
)


def test_covariance_ellipse_axes_and_direction() -> None:
    major, minor, angle = covariance_ellipse(np.diag([4.0, 1.0]))  # sigma 2 along x, 1 along y
    assert (major, minor) == pytest.approx((8.0, 4.0)) and abs(np.sin(angle)) == pytest.approx(0.0, abs=1e-12)
    rotation = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    major, minor, angle = covariance_ellipse(rotation @ np.diag([9.0, 0.25]) @ rotation.T, n_sigma=1.0)
    assert (major, minor) == pytest.approx((6.0, 1.0)) and np.tan(angle) == pytest.approx(np.tan(0.5))
    assert covariance_ellipse(np.array([[1.0, 1.0], [1.0, 1.0 - 1e-17]]))[1] == 0.0  # round-off: no NaN


def test_scan_in_map_and_display_subset() -> None:
    points = scan_in_map(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([2.0, 3.0, np.pi / 2]))
    assert points == pytest.approx(np.array([[2.0, 4.0], [1.0, 3.0]]))
    assert scan_in_map(np.zeros((0, 2)), np.zeros(3)).shape == (0, 2)
    assert list(display_subset(5, 10)) == [0, 1, 2, 3, 4]
    assert list(display_subset(9, 3)) == [0, 4, 8] and len(display_subset(10_000, 1000)) == 1000


def test_occupancy_colours_follow_the_grid() -> None:
    grid = np.array([[0, 100], [-1, 0]], dtype=np.int8)
    rgba = occupancy_rgba(OccupancyMap.from_array(grid, 0.5, (0.0, 0.0, 0.0)))
    assert tuple(rgba[0, 0]) == FREE_RGBA and tuple(rgba[0, 1]) == OCCUPIED_RGBA and tuple(rgba[1, 0]) == UNKNOWN_RGBA
