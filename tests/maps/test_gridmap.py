"""Occupancy grid mapping with known poses: hand-worked cells, clamping, a simulated room, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.errors import MapError
from vlmgloc.maps import OccupancyMap
from vlmgloc.maps.gridmap import GridMappingConfig, LogOddsGrid, build_occupancy_map, map_bounds


def _cell(grid: LogOddsGrid, x: float, y: float) -> tuple[int, int]:
    col = int(math.floor((x - grid.origin[0]) / grid.config.resolution))
    row = int(math.floor((y - grid.origin[1]) / grid.config.resolution))
    return row, col


def test_single_beam_marks_free_cells_then_the_endpoint():
    config = GridMappingConfig(resolution=0.1)
    grid = LogOddsGrid((-1.0, -1.0, 3.0, 1.0), config)
    grid.integrate([0.05, 0.05, 0.0], [1.0], [0.0])
    along = grid.logodds[_cell(grid, 0.05, 0.05)[0]]
    end_col = _cell(grid, 1.05, 0.05)[1]
    start_col = _cell(grid, 0.05, 0.05)[1]
    np.testing.assert_allclose(along[start_col:end_col], config.l_free)
    assert along[end_col] == pytest.approx(config.l_occ)
    assert np.all(along[end_col + 1 :] == 0.0) and np.all(along[:start_col] == 0.0)
    occupancy = grid.to_occupancy_map()
    row = _cell(grid, 0.05, 0.05)[0]
    assert occupancy.grid[row, end_col] == 100
    assert np.all(occupancy.grid[row, start_col:end_col] == 0)
    assert occupancy.grid[row, end_col + 1] == -1
    assert occupancy.grid[row + 3, start_col] == -1  # never seen


def test_a_cell_hit_in_a_scan_is_not_freed_by_a_longer_beam_of_the_same_scan():
    config = GridMappingConfig(resolution=0.1)
    grid = LogOddsGrid((-1.0, -1.0, 3.0, 1.0), config)
    grid.integrate([0.05, 0.05, 0.0], [1.0, 2.0], [0.0, 0.0])
    row, col = _cell(grid, 1.05, 0.05)
    assert grid.logodds[row, col] == pytest.approx(config.l_occ)
    assert grid.logodds[_cell(grid, 2.05, 0.05)] == pytest.approx(config.l_occ)
    assert grid.logodds[_cell(grid, 1.55, 0.05)] == pytest.approx(config.l_free)


def test_log_odds_are_clamped():
    config = GridMappingConfig(resolution=0.1, l_min=-2.0, l_max=2.0)
    grid = LogOddsGrid((-1.0, -1.0, 3.0, 1.0), config)
    for _ in range(50):
        grid.integrate([0.05, 0.05, 0.0], [1.0], [0.0])
    assert grid.logodds[_cell(grid, 1.05, 0.05)] == pytest.approx(2.0)
    assert grid.logodds[_cell(grid, 0.55, 0.05)] == pytest.approx(-2.0)
    assert grid.scans_integrated == 50


def test_no_returns_and_long_beams():
    ignore = LogOddsGrid((-1.0, -1.0, 5.0, 1.0), GridMappingConfig(resolution=0.1))
    ignore.integrate([0.05, 0.05, 0.0], [np.nan], [0.0])
    assert not ignore.observed.any()
    clear = LogOddsGrid((-1.0, -1.0, 5.0, 1.0), GridMappingConfig(resolution=0.1, no_return_free_m=2.0))
    clear.integrate([0.05, 0.05, 0.0], [np.nan], [0.0])
    assert clear.observed.sum() == 20 and clear.logodds.max() == 0.0
    cut = LogOddsGrid((-1.0, -1.0, 5.0, 1.0), GridMappingConfig(resolution=0.1, max_usable_range_m=1.0))
    cut.integrate([0.05, 0.05, 0.0], [3.0], [0.0])
    assert cut.observed.sum() == 10 and cut.logodds.max() == 0.0


def _room() -> OccupancyMap:
    grid = np.zeros((80, 120), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    grid[30:50, 55:60] = 100
    return OccupancyMap.from_array(grid, 0.05, origin=(-1.0, -2.0, 0.0))


def test_map_of_a_simulated_room_matches_the_room(rng):
    truth = _room()
    poses = np.column_stack([rng.uniform(-0.5, 4.5, 60), rng.uniform(-1.5, 1.5, 60), rng.uniform(-np.pi, np.pi, 60)])
    poses = poses[truth.distance_at(poses[:, :2]) > 0.3]
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    ranges = truth.raycast(poses, angles, max_range=20.0)
    built = build_occupancy_map(poses, ranges, angles, GridMappingConfig(resolution=0.05, padding_m=0.5))
    occupied_xy = built.cell_to_world(np.argwhere(built.occupied_mask)[:, ::-1])
    free_xy = built.cell_to_world(np.argwhere(built.free_mask)[:, ::-1])
    assert len(occupied_xy) > 300 and len(free_xy) > 3000
    assert np.mean(truth.distance_at(occupied_xy) <= 0.075) > 0.97
    assert np.mean(truth.is_free(free_xy)) > 0.99
    wall_cells = truth.cell_to_world(np.argwhere(truth.occupied_mask)[:, ::-1])
    inner = wall_cells[(wall_cells[:, 0] > 1.7) & (wall_cells[:, 0] < 2.0)]
    assert np.mean(built.distance_at(inner, outside=9.0) <= 0.2) > 0.5  # the pillar is there


def test_map_bounds_cover_poses_and_endpoints():
    config = GridMappingConfig(padding_m=0.5)
    bounds = map_bounds([[0.0, 0.0, 0.0]], [(np.array([2.0, np.nan]), np.array([0.0, np.pi / 2]))], config)
    assert bounds == pytest.approx((-0.5, -0.5, 2.5, 0.5))


def test_bad_input_is_a_map_error():
    with pytest.raises(MapError, match="resolution"):
        GridMappingConfig(resolution=0.0)
    with pytest.raises(MapError, match="l_occ"):
        GridMappingConfig(l_occ=-1.0)
    with pytest.raises(MapError, match="free_logodds"):
        GridMappingConfig(free_logodds=1.0)
    with pytest.raises(MapError, match="ranges"):
        build_occupancy_map(np.zeros((2, 3)), np.ones((3, 4)), np.zeros(4))
    with pytest.raises(MapError, match="no scans"):
        build_occupancy_map(np.zeros((0, 3)), np.ones((0, 4)), np.zeros(4))
    grid = LogOddsGrid((0.0, 0.0, 1.0, 1.0), GridMappingConfig())
    with pytest.raises(MapError, match="angles"):
        grid.integrate([0.5, 0.5, 0.0], [1.0, 2.0], [0.0])
