"""Visibility: FOV, range and occlusion against hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.visibility import visible_landmarks


def walled_map() -> OccupancyMap:
    """12 m x 6 m at 0.1 m, free except a block x in [6.0, 6.5), y in [2.0, 4.0)."""
    grid = np.zeros((60, 120), dtype=np.int8)
    grid[20:40, 60:65] = 100
    return OccupancyMap.from_array(grid, 0.1)


POINT = np.array([[1.0, 3.0]])
LANDMARKS = np.array(
    [
        [4.0, 3.0],  # 0: 3 m straight ahead
        [1.0 + 2 * math.cos(math.radians(35)), 3.0 + 2 * math.sin(math.radians(35))],  # 1: 35 deg left
        [1.0 + 2 * math.cos(math.radians(45)), 3.0 + 2 * math.sin(math.radians(45))],  # 2: 45 deg: no bin sees it
        [6.02, 3.0],  # 3: on the block's face (2 cm inside)
        [8.0, 3.0],  # 4: behind the block
        [1.0, 5.5],  # 5: 2.5 m to the left (90 deg)
        [0.5, 3.0],  # 6: 0.5 m behind
        [1.0, 3.0 - 11.0],  # 7: beyond the 10 m range
    ]
)


def entries(table) -> set[tuple[int, int]]:
    return set(zip(table.cell.tolist(), table.landmark.tolist()))


def test_fov_range_and_occlusion_hand_worked():
    table = visible_landmarks(POINT, 4, LANDMARKS, walled_map(), fov_deg=80.0, max_range_m=10.0)
    # heading bins: 0 -> 0 rad, 1 -> pi/2, 2 -> pi, 3 -> -pi/2
    assert entries(table) == {(0, 0), (0, 1), (0, 3), (1, 5), (2, 6)}
    by_pair = {(c, lm): (d, b) for c, lm, d, b in zip(table.cell, table.landmark, table.distance, table.bearing)}
    assert by_pair[(0, 0)][0] == np.float64(3.0)
    assert math.isclose(by_pair[(0, 1)][1], math.radians(35), abs_tol=1e-9)
    assert math.isclose(by_pair[(0, 1)][0], 2.0, abs_tol=1e-9)
    assert math.isclose(by_pair[(1, 5)][1], 0.0, abs_tol=1e-9)
    assert math.isclose(abs(by_pair[(2, 6)][1]), 0.0, abs_tol=1e-9)
    # sorted by cell, then distance
    assert np.all(np.diff(table.cell) >= 0)
    assert table.of_cell(0).tolist() == [1, 0, 3]


def test_fov_edge_and_wide_fov():
    # at fov 90 deg the 45-degree landmark sits exactly on the edge of bins 0 and 1: both see it
    table = visible_landmarks(POINT, 4, LANDMARKS[[2]], walled_map(), fov_deg=90.0, max_range_m=10.0)
    assert entries(table) == {(0, 0), (1, 0)}
    bearings = sorted(table.bearing.tolist())
    assert np.allclose(bearings, [-math.pi / 4, math.pi / 4])
    # a 360-degree camera sees every unoccluded landmark in range from every heading, once
    table = visible_landmarks(POINT, 4, LANDMARKS, walled_map(), fov_deg=360.0, max_range_m=10.0)
    assert entries(table) == {(h, lm) for h in range(4) for lm in (0, 1, 2, 3, 5, 6)}


def test_tolerance_decides_face_landmarks():
    deep = np.array([[6.45, 3.0]])  # 0.45 m inside the block: further than the 0.3 m tolerance
    assert len(visible_landmarks(POINT, 4, deep, walled_map(), 80.0, 10.0)) == 0
    assert len(visible_landmarks(POINT, 4, deep, walled_map(), 80.0, 10.0, tolerance_m=0.5)) == 1


def test_many_points_match_one_by_one():
    occ = walled_map()
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(0.2, 5.8, 30), rng.uniform(0.2, 5.8, 30)])
    landmarks = np.column_stack([rng.uniform(0, 12, 15), rng.uniform(0, 6, 15)])
    together = visible_landmarks(points, 8, landmarks, occ, 60.0, 6.0)
    single = set()
    for k, p in enumerate(points):
        t = visible_landmarks(p[None], 8, landmarks, occ, 60.0, 6.0)
        single |= {(k * 8 + c, lm) for c, lm in entries(t)}
    assert entries(together) == single
    assert len(together) > 0


def _table_rows(table) -> list[tuple[int, int, float, float]]:
    return list(zip(table.cell.tolist(), table.landmark.tolist(), table.distance.tolist(), table.bearing.tolist()))


@pytest.mark.parametrize("mount", [None, (0.3, -0.1, 0.2)])
def test_wanted_cells_give_exactly_their_rows_of_the_whole_table(mount):
    """``cells=`` (update-map's partial rebuild) gives the whole table's rows of those cells, in order."""
    occ = walled_map()
    rng = np.random.default_rng(5)
    points = np.column_stack([rng.uniform(0.2, 11.8, 40), rng.uniform(0.2, 5.8, 40)])
    landmarks = np.column_stack([rng.uniform(0, 12, 60), rng.uniform(0, 6, 60)])
    whole = visible_landmarks(points, 8, landmarks, occ, 60.0, 6.0, mount=mount)
    cells = np.sort(rng.choice(40 * 8, size=90, replace=False))
    part = visible_landmarks(points, 8, landmarks, occ, 60.0, 6.0, mount=mount, cells=cells)
    wanted = set(cells.tolist())
    assert _table_rows(part) == [row for row in _table_rows(whole) if row[0] in wanted]
    assert len(part) > 0
    assert len(visible_landmarks(points, 8, landmarks, occ, 60.0, 6.0, mount=mount, cells=cells[:0])) == 0


@pytest.mark.parametrize("fov_deg", [20.0, 60.0, 90.0, 120.0, 200.0, 360.0])
def test_camera_cone_pairs_equal_the_range_disc_pairs_inside_the_cone(fov_deg):
    """The cone search (a circle around each cone) finds exactly the range-disc pairs inside the cone,
    with the same distances and angles, whatever the field of view."""
    from vlmgloc.semantic.visibility import unoccluded_pairs

    occ = walled_map()
    rng = np.random.default_rng(11)
    points = np.column_stack([rng.uniform(0.2, 11.8, 200), rng.uniform(0.2, 5.8, 200)])
    headings = rng.uniform(-math.pi, math.pi, 200)
    landmarks = np.column_stack([rng.uniform(0, 12, 80), rng.uniform(0, 6, 80)])
    # landmarks exactly at the range and on the cone's edges of the first point
    for offset in (-0.5, 0.0, 0.5):
        angle = headings[0] + offset * math.radians(min(fov_deg, 359.0))
        landmarks = np.vstack([landmarks, points[0] + 4.0 * np.array([math.cos(angle), math.sin(angle)])])
    cone = unoccluded_pairs(points, landmarks, occ, 4.0, headings=headings, fov_deg=fov_deg)
    disc = unoccluded_pairs(points, landmarks, occ, 4.0)
    relative = (disc[3] - headings[disc[0]] + math.pi) % (2.0 * math.pi) - math.pi
    inside = np.abs(relative) <= 0.5 * math.radians(fov_deg)

    def rows(pairs, keep=None):
        keep = np.ones(pairs[0].shape[0], dtype=bool) if keep is None else keep
        return sorted(zip(*(a[keep].tolist() for a in pairs)))

    assert rows(cone) == rows(disc, inside)
    assert len(rows(cone)) > 0
    # a pose of no heading sees nothing; the others are unaffected
    headings[:50] = np.nan
    blind = unoccluded_pairs(points, landmarks, occ, 4.0, headings=headings, fov_deg=fov_deg)
    assert rows(blind) == rows(disc, inside & (disc[0] >= 50))


# --------------------------------------------------------------------------- the camera model behind the map
def test_map_visibility_comes_from_the_dataset_camera(caplog):
    from vlmgloc.config import SemanticMapConfig, preset
    from vlmgloc.data import CameraModel
    from vlmgloc.semantic.build import semantic_map_from_landmarks
    from vlmgloc.semantic.encoder import HashingEncoder
    from vlmgloc.semantic.landmarks import Landmark
    from vlmgloc.semantic.visibility import resolve_camera_visibility

    wide = CameraModel(hfov_deg=80.5, width=640, height=480, max_range_m=10.0)
    narrow = CameraModel(hfov_deg=60.0, width=640, height=480, max_range_m=6.0)
    assert resolve_camera_visibility(SemanticMapConfig(), narrow).fov_deg == pytest.approx(60.0)
    assert resolve_camera_visibility(SemanticMapConfig(), narrow).fov_source == "dataset camera"
    # the same landmarks seen through the two cameras: the 35 deg one only fits the wide cone
    # (half-FOV 40.25 deg vs 30 deg), the 3 m one is seen by both
    occ = walled_map()
    landmarks = [Landmark(i, float(x), float(y), f"object {i}", "S") for i, (x, y) in enumerate(LANDMARKS[:2])]
    maps = {
        cam.hfov_deg: semantic_map_from_landmarks(
            occ, landmarks, preset("lab"), HashingEncoder(), progress=False, camera=cam
        )
        for cam in (wide, narrow)
    }
    assert maps[60.0].visibility.fov_deg == pytest.approx(60.0) and maps[60.0].visibility.max_range_m == 6.0
    cell = int(maps[80.5].cell_of(np.array([[1.0, 3.0, 0.0]]))[0])
    assert maps[80.5].strings[maps[80.5].string_index[cell]] == "[Static] object 0; [Static] object 1"
    assert maps[60.0].strings[maps[60.0].string_index[cell]] == "[Static] object 0"
    # an explicit setting wins and says so when it disagrees with the data
    with caplog.at_level("WARNING"):
        forced = resolve_camera_visibility(SemanticMapConfig(fov_deg=80.5), narrow)
    assert forced.fov_deg == 80.5 and forced.fov_source == "config"
    assert "set explicitly but the dataset camera spans 60.0 deg: using 80.5" in caplog.text


def test_camera_fov_follows_the_intrinsics_and_range_defaults():
    from vlmgloc.config import SemanticMapConfig
    from vlmgloc.data import CameraModel
    from vlmgloc.errors import SemanticMapError
    from vlmgloc.semantic.visibility import camera_fov_deg, resolve_camera_visibility

    # fx = 320 on a 640-wide image: atan(1) + atan(1) = 90 deg, whatever hfov_deg says
    calibrated = CameraModel(hfov_deg=70.0, width=640, height=480, fx=320.0)
    assert camera_fov_deg(calibrated) == pytest.approx(90.0)
    # no max_range_m in the dataset: the config's default (6 m for the grocery presets)
    unstated = resolve_camera_visibility(SemanticMapConfig(default_max_range_m=6.0), calibrated)
    assert (unstated.max_range_m, unstated.range_source) == (6.0, "default")
    with pytest.raises(SemanticMapError, match="field of view is unknown"):
        resolve_camera_visibility(SemanticMapConfig(), None)


def test_mounted_camera_hand_worked_and_consistent():
    # a mount with no offset gives the same table as none
    plain = visible_landmarks(POINT, 4, LANDMARKS, walled_map(), fov_deg=80.0, max_range_m=10.0)
    same = visible_landmarks(POINT, 4, LANDMARKS, walled_map(), fov_deg=80.0, max_range_m=10.0, mount=(1e-12, 0.0, 0.0))
    assert entries(same) == entries(plain)
    np.testing.assert_allclose(same.distance, plain.distance, atol=1e-9)
    np.testing.assert_allclose(same.bearing, plain.bearing, atol=1e-9)
    # camera 1 m ahead of the robot: from heading 0 it is at (2, 3), 2 m from landmark 0; from heading pi it is
    # at (0, 3), already past landmark 6 (0.5 m behind the robot, now behind the camera); from pi/2 at (1, 4),
    # 1.5 m from landmark 5
    table = visible_landmarks(POINT, 4, LANDMARKS, walled_map(), fov_deg=80.0, max_range_m=10.0, mount=(1.0, 0.0, 0.0))
    by_pair = {(c, lm): (d, b) for c, lm, d, b in zip(table.cell, table.landmark, table.distance, table.bearing)}
    assert by_pair[(0, 0)][0] == np.float64(2.0) and (2, 6) in entries(plain) and (2, 6) not in by_pair
    assert math.isclose(by_pair[(1, 5)][0], 1.5, abs_tol=1e-9)
    # a camera turned 90 deg left on a robot facing 0 looks along pi/2: landmark 5 straight ahead
    turned = visible_landmarks(
        POINT, 4, LANDMARKS, walled_map(), fov_deg=80.0, max_range_m=10.0, mount=(0.0, 0.0, math.pi / 2)
    )
    by_pair = {(c, lm): b for c, lm, b in zip(turned.cell, turned.landmark, turned.bearing)}
    assert math.isclose(by_pair[(0, 5)], 0.0, abs_tol=1e-9) and (0, 0) not in by_pair


def test_a_map_built_for_another_camera_is_reported():
    from vlmgloc.data import CameraModel
    from vlmgloc.semantic.visibility import CameraVisibility, map_camera_mismatch

    built = CameraVisibility(80.5, 10.0, "dataset camera", "dataset camera")
    assert map_camera_mismatch(built, CameraModel(hfov_deg=80.5, width=640, height=480, max_range_m=10.0)) is None
    text = map_camera_mismatch(built, CameraModel(hfov_deg=60.0, width=640, height=480, max_range_m=6.0))
    assert "80.5 deg / 10.0 m" in text and "60.0 deg / 6.0 m" in text and "build-map" in text
    assert "records no camera model" in map_camera_mismatch(None, CameraModel(hfov_deg=60.0, width=640, height=480))
