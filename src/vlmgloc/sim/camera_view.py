"""What the camera can see: field of view, range, facing and 2D occlusion, for many poses at once.

An object is visible from a camera pose when its centre lies within the horizontal FOV and the
range limit, a surface object (``normal`` set: a product on a shelf face, a sign on a wall) is seen
from the side it faces at less than ``max_incidence`` from its normal, and the sight line is free.
The sight line of a surface object ends a little in front of the surface (``face_offset``), so the
shelf it stands on never hides it; other sight lines may touch an occupied cell ``slack_m`` before
the object (the desk a monitor stands on). Every occupied cell is taken to be taller than the
camera (a 2D world), and people are discs that block sight lines as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import wrap_angle
from vlmgloc.maps import OccupancyMap
from vlmgloc.sim.sensors import ray_disc_ranges
from vlmgloc.sim.world import WorldObject

__all__ = ["ObjectArrays", "object_arrays", "visible_pairs", "visible_explicit"]

FACE_OFFSET_M = 0.08
MAX_INCIDENCE_RAD = math.radians(80.0)


@dataclass
class ObjectArrays:
    """Object geometry as arrays: xy (O, 2), normal (O,) NaN for none, slack (O,)."""

    xy: NDArray[np.float64]
    normal: NDArray[np.float64]
    slack: NDArray[np.float64]


def object_arrays(objects: list[WorldObject]) -> ObjectArrays:
    return ObjectArrays(
        xy=np.array([[o.x, o.y] for o in objects], dtype=np.float64).reshape(-1, 2),
        normal=np.array([np.nan if o.normal is None else o.normal for o in objects], dtype=np.float64),
        slack=np.array([o.slack_m for o in objects], dtype=np.float64),
    )


def visible_explicit(
    occ: OccupancyMap,
    cams: NDArray[np.float64],
    xy: NDArray[np.float64],
    normal: NDArray[np.float64],
    slack: NDArray[np.float64],
    fov_rad: float,
    max_range: float,
    occluders: NDArray[np.float64] | None = None,
    occluder_radius: float = 0.25,
    face_offset: float = FACE_OFFSET_M,
    max_incidence: float = MAX_INCIDENCE_RAD,
) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """Visibility of object ``i`` from camera ``i`` for N explicit pairs.

    Args:
        cams: (N, 3) camera poses; xy: (N, 2) object centres; normal: (N,) facing (NaN: none);
        slack: (N,) allowed early hit; occluders: (N, P, 2) disc centres (NaN: absent) or None.

    Returns:
        (visible (N,), range (N,), bearing (N,)) with range/bearing of the object centre.
    """
    d = xy - cams[:, :2]
    rng_m = np.hypot(d[:, 0], d[:, 1])
    bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - cams[:, 2])
    ok = (rng_m <= max_range) & (np.abs(bearing) <= 0.5 * fov_rad) & (rng_m > 1e-6)
    faced = ~np.isnan(normal)
    n = np.where(faced, normal, 0.0)
    nx, ny = np.cos(n), np.sin(n)
    cos_inc = (-d[:, 0] * nx - d[:, 1] * ny) / np.maximum(rng_m, 1e-9)
    ok &= ~faced | (cos_inc >= math.cos(max_incidence))
    target = xy + np.where(faced[:, None], face_offset * np.column_stack([nx, ny]), 0.0)
    td = target - cams[:, :2]
    dist = np.hypot(td[:, 0], td[:, 1])
    idx = np.nonzero(ok)[0]
    if len(idx):
        rays = np.column_stack([cams[idx, :2], np.arctan2(td[idx, 1], td[idx, 0])])
        hit = occ.raycast(rays, np.zeros(1), float(dist[idx].max()) + 0.1, unknown_blocks=True)[:, 0]
        need = dist[idx] - slack[idx] - occ.resolution
        clear = hit >= need
        if occluders is not None and occluders.shape[1] > 0:
            people = ray_disc_ranges(cams[idx, :2], rays[:, 2:3], occluders[idx], occluder_radius)[:, 0]
            clear &= people >= need
        ok[idx] = clear
    return ok, rng_m, bearing


def visible_pairs(
    occ: OccupancyMap,
    poses: NDArray[np.float64],
    objects: ObjectArrays,
    fov_rad: float,
    max_range: float,
    people: NDArray[np.float64] | None = None,
    person_radius: float = 0.25,
    chunk_pairs: int = 2_000_000,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """All visible (frame, object) pairs for poses (F, 3): ``(frame_idx, obj_idx, range, bearing)``.

    ``people`` (F, P, 2) are per-frame occluding discs (NaN where absent).
    """
    n_obj = len(objects.xy)
    out_f, out_o, out_r, out_b = [], [], [], []
    if n_obj == 0 or len(poses) == 0:
        empty_i = np.zeros(0, dtype=np.int64)
        return empty_i, empty_i, np.zeros(0), np.zeros(0)
    step = max(1, chunk_pairs // n_obj)
    for f0 in range(0, len(poses), step):
        block = poses[f0 : f0 + step]
        d = objects.xy[None, :, :] - block[:, None, :2]
        r = np.hypot(d[..., 0], d[..., 1])
        b = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - block[:, 2:3])
        cand = (r <= max_range) & (np.abs(b) <= 0.5 * fov_rad)
        fi, oi = np.nonzero(cand)
        if len(fi) == 0:
            continue
        occl = None if people is None else people[f0 + fi]
        vis, rr, bb = visible_explicit(
            occ,
            block[fi],
            objects.xy[oi],
            objects.normal[oi],
            objects.slack[oi],
            fov_rad,
            max_range,
            occl,
            person_radius,
        )
        out_f.append(fi[vis] + f0)
        out_o.append(oi[vis])
        out_r.append(rr[vis])
        out_b.append(bb[vis])
    if not out_f:
        empty_i = np.zeros(0, dtype=np.int64)
        return empty_i, empty_i, np.zeros(0), np.zeros(0)
    return (
        np.concatenate(out_f).astype(np.int64),
        np.concatenate(out_o).astype(np.int64),
        np.concatenate(out_r),
        np.concatenate(out_b),
    )
