"""The pose grid: cells of known poses, the lattice over free space."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.semantic_maps import small_grid
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.pose_grid import PoseGrid


def test_cell_of_known_answers():
    grid = small_grid()
    poses = np.array(
        [
            [1.0, 2.0, 0.0],  # lattice (0, 0), heading 0 -> cell 0
            [1.74, 2.26, np.pi / 2],  # nearest lattice (row 1, col 1) = xy 4, heading bin 1 -> 17
            [1.5, 2.0, -np.pi / 2],  # xy 1, bin 3 -> 7
            [1.5, 2.0, np.pi],  # xy 1, bin 2 -> 6
            [1.5, 2.0, -3.0],  # -3 rad is nearest to pi -> bin 2 -> 6
            [2.0, 2.5, 0.0],  # lattice (1, 2) has no cell
            [0.6, 2.0, 0.0],  # left of the lattice
            [np.nan, 2.0, 0.0],
        ]
    )
    assert grid.cell_of(poses).tolist() == [0, 17, 7, 6, 6, -1, -1, -1]
    # every cell's own pose maps back to it
    assert np.array_equal(grid.cell_of(grid.poses()), np.arange(grid.n_cells))


def test_over_free_space_keeps_free_lattice_points():
    grid_values = np.zeros((20, 40), dtype=np.int8)  # 2 m x 4 m at 0.1 m
    grid_values[:, 22:24] = 100  # a wall at x in [2.2, 2.4)
    occ = OccupancyMap.from_array(grid_values, 0.1, (0.0, 0.0, 0.0))
    grid = PoseGrid.over_free_space(occ, 0.5, 8)
    assert grid.origin == pytest.approx((0.25, 0.25))  # 0.1 m cells: the centre of cell (2, 2)
    assert grid.shape == (4, 8)
    xy = grid.xy
    assert np.all(occ.is_free(xy))
    assert grid.n_xy == 4 * 8 - 4  # the lattice column x = 2.25 lies in the wall
    assert not np.any(np.isclose(xy[:, 0], 2.25))
