"""The map from ROS: an OccupancyGrid message to an OccupancyMap, and the check against the dataset's grid."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from vlmgloc.errors import MapError
from vlmgloc.maps.occupancy import OccupancyMap
from vlmgloc.ros.map_source import check_same_grid, occupancy_map_of_grid
from vlmgloc.ros.messages import quaternion_xyzw


def grid_msg(grid: np.ndarray, resolution: float, origin: tuple[float, float, float]) -> SimpleNamespace:
    q = quaternion_xyzw(origin[2])
    pose = SimpleNamespace(
        position=SimpleNamespace(x=origin[0], y=origin[1], z=0.0),
        orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    info = SimpleNamespace(resolution=resolution, width=grid.shape[1], height=grid.shape[0], origin=pose)
    return SimpleNamespace(info=info, data=grid.reshape(-1).tolist())


@pytest.fixture
def dataset_map() -> OccupancyMap:
    grid = np.zeros((4, 6), dtype=np.int8)
    grid[0, :] = 100
    grid[3, 5] = -1
    return OccupancyMap(grid, 0.05, (-1.0, 2.0, 0.0), "map.yaml")


def test_a_grid_message_round_trips_row_0_at_the_lowest_y(dataset_map):
    received = occupancy_map_of_grid(grid_msg(dataset_map.grid, 0.05, (-1.0, 2.0, 0.0)), "topic /map")
    assert np.array_equal(received.grid, dataset_map.grid) and received.origin == pytest.approx((-1.0, 2.0, 0.0))
    assert received.content_hash == dataset_map.content_hash  # the semantic map's own identity check agrees
    assert check_same_grid(received, dataset_map) is None


@pytest.mark.parametrize(
    ("resolution", "shape", "origin", "expected"),
    [
        (0.1, (4, 6), (-1.0, 2.0, 0.0), "resolution 0.1 m (the dataset's is 0.05 m)"),
        (0.05, (4, 7), (-1.0, 2.0, 0.0), "size 7 x 4 cells (the dataset's is 6 x 4)"),
        (0.05, (4, 6), (-0.5, 2.0, 0.0), "origin (-0.500, 2.000, 0.0000)"),
        (0.05, (4, 6), (-1.0, 2.0, 0.1), "origin (-1.000, 2.000, 0.1000)"),
    ],
)
def test_another_grid_is_refused_with_what_differs(dataset_map, resolution, shape, origin, expected):
    received = occupancy_map_of_grid(grid_msg(np.zeros(shape, dtype=np.int8), resolution, origin), "topic /map")
    with pytest.raises(MapError, match="not the grid the semantic map was built on") as error:
        check_same_grid(received, dataset_map)
    assert expected in str(error.value) and "topic /map" in str(error.value)


def test_same_geometry_other_cells_is_a_warning(dataset_map):
    cells = dataset_map.grid.copy()
    cells[1, 1:3] = 100
    received = occupancy_map_of_grid(grid_msg(cells, 0.05, (-1.0, 2.0, 0.0)), "service /static_map")
    warning = check_same_grid(received, dataset_map)
    assert warning is not None and "2 of 24 cells differ" in warning


def test_a_message_with_the_wrong_number_of_cells_is_an_error(dataset_map):
    msg = grid_msg(dataset_map.grid, 0.05, (0.0, 0.0, 0.0))
    msg.data = msg.data[:-1]
    with pytest.raises(MapError, match="6 x 4 cells but carries 23 values"):
        occupancy_map_of_grid(msg, "topic /map")
