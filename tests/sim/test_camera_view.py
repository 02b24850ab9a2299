"""FOV, range, facing and occlusion against hand-built tiny worlds; box projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.data import CameraModel
from vlmgloc.maps import OccupancyMap
from vlmgloc.sim.camera_view import ObjectArrays, visible_explicit, visible_pairs
from vlmgloc.sim.vlm import project_boxes

RES = 0.05
FOV = math.radians(80.0)


def room_with_wall() -> OccupancyMap:
    """A 10 x 10 m free room (walls around) with a wall slab at x in [6.5, 6.7], y in [2, 8]."""
    grid = np.zeros((200, 200), dtype=np.int8)
    grid[:2, :] = grid[-2:, :] = 100
    grid[:, :2] = grid[:, -2:] = 100
    grid[40:160, 130:134] = 100
    return OccupancyMap.from_array(grid, RES)


def vis(occ: OccupancyMap, cam, xy, normal=np.nan, slack=0.0, max_range=8.0, occluders=None) -> bool:
    ok, _, _ = visible_explicit(
        occ,
        np.array([cam], float),
        np.array([xy], float),
        np.array([normal], float),
        np.array([slack], float),
        FOV,
        max_range,
        occluders,
    )
    return bool(ok[0])


def test_object_in_front_is_visible_and_behind_wall_is_not() -> None:
    occ = room_with_wall()
    cam = (1.0, 5.0, 0.0)
    assert vis(occ, cam, (5.0, 5.0))
    assert not vis(occ, cam, (8.0, 5.0))  # behind the slab
    assert vis(occ, cam, (8.0, 9.0), max_range=9.0)  # past the slab's end, in view


def test_outside_fov_and_beyond_range_are_not_visible() -> None:
    occ = room_with_wall()
    cam = (1.0, 5.0, 0.0)
    assert not vis(occ, cam, (1.5, 8.0))  # ~80 deg to the left, outside a 80 deg FOV
    assert vis(occ, cam, (4.0, 7.0))  # ~34 deg: inside
    assert not vis(occ, cam, (5.0, 5.0), max_range=3.5)
    assert not vis(occ, (5.0, 5.0, math.pi), (6.0, 5.0))  # behind the camera


def test_surface_objects_are_seen_only_from_the_side_they_face() -> None:
    occ = room_with_wall()
    cam = (1.0, 5.0, 0.0)
    on_near_face = (6.5, 4.5)
    assert vis(occ, cam, on_near_face, normal=math.pi)  # faces the camera: its own wall does not hide it
    assert not vis(occ, cam, on_near_face, normal=0.0)  # faces away
    assert not vis(occ, cam, (6.7, 4.5), normal=0.0)  # on the far face, behind the slab
    assert vis(occ, (9.0, 5.0, math.pi), (6.7, 4.5), normal=0.0)  # seen from the far side
    assert not vis(occ, (6.3, 2.2, math.pi / 2), (6.5, 4.5), normal=math.pi)  # grazing, 85 deg incidence
    assert vis(occ, (5.9, 2.2, math.pi / 2), (6.5, 4.5), normal=math.pi)  # 75 deg incidence


def test_slack_lets_an_object_stand_on_furniture() -> None:
    grid = np.zeros((100, 100), dtype=np.int8)
    grid[45:55, 60:74] = 100  # a desk 0.7 m deep at x in [3.0, 3.7]
    occ = OccupancyMap.from_array(grid, RES)
    monitor = (3.5, 2.5)
    assert not vis(occ, (1.0, 2.5, 0.0), monitor, normal=math.pi)
    assert vis(occ, (1.0, 2.5, 0.0), monitor, normal=math.pi, slack=0.6)


def test_people_occlude() -> None:
    occ = room_with_wall()
    cam = (1.0, 5.0, 0.0)
    person = np.array([[[3.0, 5.0]]])
    assert not vis(occ, cam, (5.0, 5.0), occluders=person)
    assert vis(occ, cam, (5.0, 5.0), occluders=np.array([[[3.0, 6.0]]]))


def test_visible_pairs_matches_explicit_pairs() -> None:
    occ = room_with_wall()
    poses = np.array([[1.0, 5.0, 0.0], [9.0, 5.0, math.pi], [5.0, 1.0, math.pi / 2]])
    objects = ObjectArrays(
        xy=np.array([[5.0, 5.0], [8.0, 5.0], [6.5, 4.5], [5.0, 9.0]]),
        normal=np.array([np.nan, np.nan, math.pi, np.nan]),
        slack=np.zeros(4),
    )
    fi, oi, rr, bb = visible_pairs(occ, poses, objects, FOV, 8.0)
    pairs = set(zip(fi.tolist(), oi.tolist()))
    for f in range(3):
        for o in range(4):
            expected = vis(occ, poses[f], objects.xy[o], objects.normal[o])
            assert ((f, o) in pairs) == expected, (f, o)
    np.testing.assert_allclose(rr, np.hypot(*(objects.xy[oi] - poses[fi, :2]).T))


def test_box_centre_matches_bearing_and_shrinks_with_distance() -> None:
    camera = CameraModel(hfov_deg=80.5, width=640, height=480)
    cams = np.zeros((3, 3))
    xy = np.array([[2.0, 0.5], [4.0, 1.0], [6.0, -1.0]])
    nan = np.full(3, np.nan)
    boxes, depth, valid = project_boxes(cams, xy, nan, np.full(3, 0.5), np.tile([0.0, 1.0], (3, 1)), camera, 0.45)
    assert valid.all()
    bearing = np.arctan2(xy[:, 1], xy[:, 0])
    np.testing.assert_allclose(camera.bearing_of_box(boxes), bearing, atol=math.radians(0.5))
    np.testing.assert_allclose(depth, xy[:, 0])
    width = boxes[:, 3] - boxes[:, 1]
    near, far = project_boxes(
        np.zeros((2, 3)),
        np.array([[2.0, 0.0], [6.0, 0.0]]),
        np.full(2, np.nan),
        np.full(2, 0.5),
        np.tile([0.0, 1.0], (2, 1)),
        camera,
        0.45,
    )[0][:, [1, 3]]
    assert (near[1] - near[0]) == pytest.approx(3 * (far[1] - far[0]), rel=0.05)
    assert (width > 0).all()


def test_objects_out_of_the_vertical_view_get_no_box() -> None:
    camera = CameraModel(hfov_deg=60.0, width=640, height=480)
    # a product on the bottom shelf 0.8 m in front of a camera held at 1.4 m is below the image
    _, _, valid = project_boxes(
        np.zeros((2, 3)),
        np.array([[0.8, 0.0], [4.0, 0.0]]),
        np.full(2, np.nan),
        np.full(2, 0.3),
        np.array([[0.2, 0.45], [0.2, 0.45]]),
        camera,
        1.4,
    )
    assert valid.tolist() == [False, True]
