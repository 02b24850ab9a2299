"""OccupancyMap conversions, masks, distance field and raycasting against hand-worked answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.errors import MapError
from vlmgloc.maps import OccupancyMap


def box_world(size=100, resolution=0.1):
    """A square room: a one-cell wall around a free interior, 10 m x 10 m at 0.1 m."""
    grid = np.zeros((size, size), dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    return OccupancyMap.from_array(grid, resolution)


def test_world_cell_round_trip_with_origin_and_yaw():
    m = OccupancyMap.from_array(np.zeros((20, 30), np.int8), 0.5, origin=(-3.0, 2.0, 0.3))
    cells = np.array([[0, 0], [29, 19], [10, 7]])
    np.testing.assert_array_equal(m.world_to_cell(m.cell_to_world(cells)), cells)
    # the centre of cell (0, 0) lies half a cell along the rotated axes from the origin
    c, s = math.cos(0.3), math.sin(0.3)
    np.testing.assert_allclose(m.cell_to_world([0, 0]), [-3.0 + 0.25 * c - 0.25 * s, 2.0 + 0.25 * s + 0.25 * c])


def test_masks_and_bounds():
    grid = np.array([[0, 100, -1], [0, 0, 50]], dtype=np.int8)
    m = OccupancyMap.from_array(grid, 1.0)
    np.testing.assert_array_equal(m.free_mask, [[True, False, False], [True, True, False]])
    np.testing.assert_array_equal(m.occupied_mask, [[False, True, False], [False, False, True]])
    np.testing.assert_array_equal(m.unknown_mask, [[False, False, True], [False, False, False]])
    assert m.is_free([[0.5, 0.5], [1.5, 0.5], [-1.0, 0.0], [0.5, 1.5]]).tolist() == [True, False, False, True]
    assert m.free_area_m2 == 3.0


def test_distance_field_hand_worked():
    grid = np.zeros((5, 5), np.int8)
    grid[2, 2] = 100
    m = OccupancyMap.from_array(grid, 0.1)
    assert m.distance_field[2, 2] == 0.0
    assert m.distance_field[2, 4] == pytest.approx(0.2)
    assert m.distance_field[0, 0] == pytest.approx(math.hypot(0.2, 0.2), rel=1e-6)
    assert m.distance_at([[0.25, 0.25], [-5.0, 0.0]])[1] == np.inf


def test_raycast_hand_worked_box():
    m = box_world()
    # from the centre, walls' inner faces are 4.9 m away along the axes
    ranges = m.raycast([5.0, 5.0, 0.0], [0.0, math.pi / 2, math.pi, -math.pi / 2], 20.0)
    np.testing.assert_allclose(ranges, [4.9, 4.9, 4.9, 4.9], atol=1e-6)
    # heading is added to the bearings
    np.testing.assert_allclose(m.raycast([5.0, 5.0, math.pi / 2], [0.0], 20.0), [4.9], atol=1e-6)
    # diagonal from (2, 3): hits the bottom wall's top face y = 0.1 after 2.9 / sin(45)
    r = m.raycast([2.0, 3.0, 0.0], [-math.pi / 4], 20.0)
    assert r[0] == pytest.approx(2.9 * math.sqrt(2), abs=1e-6)


def test_raycast_max_range_and_off_map():
    m = box_world()
    assert m.raycast([5.0, 5.0, 0.0], [0.0], 2.0)[0] == 2.0
    open_map = OccupancyMap.from_array(np.zeros((10, 10), np.int8), 0.1)
    assert open_map.raycast([0.5, 0.5, 0.0], [0.3], 5.0)[0] == 5.0  # leaves the map: no hit


def test_raycast_unknown_blocks_only_when_asked():
    grid = np.zeros((10, 40), np.int8)
    grid[:, 20:] = -1
    m = OccupancyMap.from_array(grid, 0.1)
    assert m.raycast([0.55, 0.5, 0.0], [0.0], 10.0)[0] == 10.0
    assert m.raycast([0.55, 0.5, 0.0], [0.0], 10.0, unknown_blocks=True)[0] == pytest.approx(1.45, abs=1e-6)


def test_raycast_many_poses_matches_single_calls(rng):
    m = box_world()
    grid = m.grid.copy()
    grid[40:60, 30:35] = 100  # a pillar
    m = OccupancyMap.from_array(grid, 0.1)
    poses = m.sample_free(50, rng)
    bearings = np.linspace(-math.pi, math.pi, 17, endpoint=False)
    batch = m.raycast(poses, bearings, 12.0)
    assert batch.shape == (50, 17)
    for i in (0, 13, 49):
        np.testing.assert_allclose(batch[i], m.raycast(poses[i], bearings, 12.0))
    # an independent brute-force march at 1 mm agrees to within a cell
    for i in range(5):
        for j in range(0, 17, 4):
            ang = poses[i, 2] + bearings[j]
            steps = np.arange(0.0, 12.0, 0.001)
            pts = poses[i, :2] + steps[:, None] * [math.cos(ang), math.sin(ang)]
            hit = np.nonzero(m.is_occupied(pts))[0]
            expected = steps[hit[0]] if len(hit) else 12.0
            assert abs(batch[i, j] - expected) < 0.002


def test_raycast_per_pose_bearings():
    m = box_world()
    poses = np.array([[5.0, 5.0, 0.0], [5.0, 5.0, 0.0]])
    out = m.raycast(poses, np.array([[0.0, math.pi], [math.pi / 2, -math.pi / 2]]), 20.0)
    np.testing.assert_allclose(out, 4.9, atol=1e-6)


def test_sample_free_is_free_and_seeded():
    m = box_world()
    a = m.sample_free(200, np.random.default_rng(3))
    b = m.sample_free(200, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert m.is_free(a[:, :2]).all()
    assert np.all((a[:, 2] >= -math.pi) & (a[:, 2] <= math.pi))


def test_bad_maps_rejected():
    with pytest.raises(MapError):
        OccupancyMap.from_array(np.zeros((0, 3), np.int8), 0.1)
    with pytest.raises(MapError):
        OccupancyMap.from_array(np.zeros((3, 3), np.int8), -1.0)
    with pytest.raises(MapError, match=r"origin must be \(x, y, yaw\)"):
        OccupancyMap.from_array(np.zeros((3, 3), np.int8), 0.1, origin=(1.0, 2.0))
    with pytest.raises(MapError):
        OccupancyMap.from_array(np.full((3, 3), 100, np.int8), 0.1).sample_free(1, np.random.default_rng(0))


def test_content_hash_changes_with_the_map():
    a = box_world()
    b = box_world()
    assert a.content_hash == b.content_hash
    grid = a.grid.copy()
    grid[50, 50] = 100
    assert OccupancyMap.from_array(grid, 0.1).content_hash != a.content_hash


def test_raycast_along_grid_lines_from_cell_corners():
    """Rays starting on a cell boundary and running along a grid line must not crawl (regression)."""
    m = box_world()
    ranges = m.raycast([[5.0, 5.0, 0.0], [2.0, 3.0, 0.0], [2.0, 3.0, math.pi / 2]], [0.0, math.pi, -math.pi / 2], 20.0)
    np.testing.assert_allclose(ranges[0], [4.9, 4.9, 4.9], atol=1e-6)
    np.testing.assert_allclose(ranges[1], [7.9, 1.9, 2.9], atol=1e-6)
    np.testing.assert_allclose(ranges[2], [6.9, 2.9, 7.9], atol=1e-6)
