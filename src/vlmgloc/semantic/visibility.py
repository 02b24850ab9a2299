"""Which landmarks each pose cell's camera sees: range, field of view, and occlusion by the map.

Occlusion does not depend on heading, so one ray is cast per (lattice point, landmark in range) pair,
all in one vectorized raycast call. A landmark counts as unoccluded when the ray reaches to within
``tolerance_m`` of it: landmarks are fused from depth readings, so they sit on the faces of shelves,
desks and walls (or a few centimetres inside them), and their own surface must not hide them.
The field-of-view test then expands each unoccluded pair to the heading bins whose camera cone holds
it: a contiguous run of bins, computed arithmetically (no per-heading loop).

A camera mounted off the robot's origin (``mount``, from the dataset's extrinsics) sits at a different
point for each heading, so then the rays are cast once per heading bin from the camera's position.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vlmgloc.config import SemanticMapConfig
from vlmgloc.data.contract import CameraModel
from vlmgloc.errors import SemanticMapError
from vlmgloc.maps import OccupancyMap

__all__ = [
    "CameraVisibility",
    "camera_fov_deg",
    "resolve_camera_visibility",
    "map_camera_mismatch",
    "VisibilityTable",
    "default_tolerance",
    "unoccluded_pairs",
    "visible_landmarks",
]

log = logging.getLogger(__name__)

_FOV_TOLERANCE_DEG = 0.5
_RANGE_TOLERANCE_M = 0.05


@dataclass(frozen=True)
class CameraVisibility:
    """The camera cone a semantic map is raycast with, and where each value came from.

    ``fov_source`` / ``range_source`` are ``"dataset camera"``, ``"config"`` (an explicit setting) or
    ``"default"`` (``semantic_map.default_max_range_m``: neither the config nor the dataset states a range).
    """

    fov_deg: float
    max_range_m: float
    fov_source: str
    range_source: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraVisibility:
        return cls(
            float(data["fov_deg"]), float(data["max_range_m"]), str(data["fov_source"]), str(data["range_source"])
        )

    def differs_from(self, other: CameraVisibility) -> bool:
        return (
            abs(self.fov_deg - other.fov_deg) > _FOV_TOLERANCE_DEG
            or abs(self.max_range_m - other.max_range_m) > _RANGE_TOLERANCE_M
        )


def camera_fov_deg(camera: CameraModel) -> float:
    """The horizontal FOV the intrinsics span: ``atan(cx / fx) + atan((width - cx) / fx)`` in degrees.

    This is what bearings are computed with (``CameraModel.bearing_of_box``); it equals ``hfov_deg``
    when ``fx`` / ``cx`` were derived from it, and differs when a calibration states other intrinsics.
    """
    assert camera.fx is not None and camera.cx is not None
    return math.degrees(math.atan(camera.cx / camera.fx) + math.atan((camera.width - camera.cx) / camera.fx))


def resolve_camera_visibility(config: SemanticMapConfig, camera: CameraModel | None) -> CameraVisibility:
    """The FOV and range a semantic map sees with: the dataset camera's, unless the config sets them.

    An explicit ``semantic_map.fov_deg`` / ``max_range_m`` wins, with a warning when it disagrees with
    the dataset camera (the map then sees something the camera cannot, or misses what it can). Without
    a camera (maps built from landmarks alone) the config's values or its range default are used.
    """
    data_fov = camera_fov_deg(camera) if camera is not None else None
    data_range = camera.max_range_m if camera is not None and "max_range_m" in camera.model_fields_set else None
    if camera is not None and data_fov is not None and abs(data_fov - camera.hfov_deg) > _FOV_TOLERANCE_DEG:
        log.warning(
            "dataset camera: hfov_deg %.1f disagrees with its intrinsics (fx %.1f, cx %.1f, width %d "
            "span %.1f deg); the map uses the intrinsics' %.1f deg, as bearings do",
            camera.hfov_deg,
            camera.fx,
            camera.cx,
            camera.width,
            data_fov,
            data_fov,
        )
    if config.fov_deg is not None:
        fov, fov_source = float(config.fov_deg), "config"
        if data_fov is not None and abs(fov - data_fov) > _FOV_TOLERANCE_DEG:
            log.warning(
                "semantic_map.fov_deg = %.1f is set explicitly but the dataset camera spans %.1f deg: "
                "using %.1f (the config)",
                fov,
                data_fov,
                fov,
            )
    elif data_fov is not None:
        fov, fov_source = data_fov, "dataset camera"
    else:
        raise SemanticMapError(
            "no camera model and no semantic_map.fov_deg: the map's field of view is unknown "
            "(pass the dataset's camera, or set semantic_map.fov_deg)"
        )
    if config.max_range_m is not None:
        max_range, range_source = float(config.max_range_m), "config"
        if data_range is not None and abs(max_range - data_range) > _RANGE_TOLERANCE_M:
            log.warning(
                "semantic_map.max_range_m = %.2f is set explicitly but the dataset camera states "
                "max_range_m %.2f: using %.2f (the config)",
                max_range,
                data_range,
                max_range,
            )
    elif data_range is not None:
        max_range, range_source = float(data_range), "dataset camera"
    else:
        max_range, range_source = float(config.default_max_range_m), "default"
    return CameraVisibility(fov, max_range, fov_source, range_source)


def map_camera_mismatch(built: CameraVisibility | None, camera: CameraModel) -> str | None:
    """Why a semantic map does not fit the camera it is about to be queried with (None: it fits).

    A map raycast with another field of view or range describes scenes the live camera never sees
    whole (or sees more of), which biases every cosine; ``localize`` warns with this text.
    """
    if built is None:
        return "the semantic map records no camera model (built by an older vlmgloc): rebuild it with build-map"
    expected = resolve_camera_visibility(SemanticMapConfig(), camera)
    if not built.differs_from(expected):
        return None
    return (
        f"the semantic map was built for a {built.fov_deg:.1f} deg / {built.max_range_m:.1f} m camera "
        f"({built.fov_source}), but this dataset's camera is {expected.fov_deg:.1f} deg / "
        f"{expected.max_range_m:.1f} m: rebuild it with build-map unless that is intended"
    )


@dataclass
class VisibilityTable:
    """Visible (cell, landmark) entries, sorted by cell then distance.

    Attributes:
        cell: (P,) pose cell ``xy * heading_bins + heading_bin``.
        landmark: (P,) landmark index.
        distance: (P,) metres from the cell to the landmark.
        bearing: (P,) landmark bearing relative to the cell heading (radians, counter-clockwise positive).
    """

    cell: NDArray[np.int64]
    landmark: NDArray[np.int64]
    distance: NDArray[np.float64]
    bearing: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.cell.shape[0])

    def of_cell(self, cell: int) -> NDArray[np.int64]:
        """Landmarks visible from one cell, nearest first."""
        lo, hi = np.searchsorted(self.cell, [cell, cell + 1])
        return self.landmark[lo:hi]


def default_tolerance(occupancy_map: OccupancyMap) -> float:
    """0.3 m or two map cells, whichever is larger."""
    return max(0.3, 2.0 * occupancy_map.resolution)


def _cone_cover(max_range_m: float, fov_deg: float) -> tuple[float, float]:
    """(offset along the heading, radius) of the smallest circle holding a camera cone of ``fov_deg``
    and ``max_range_m`` (apex at the camera): through the apex and both ends of the arc up to a
    90 deg field of view, on the arc's chord up to 180 deg, the whole range disc beyond."""
    half = 0.5 * math.radians(fov_deg)
    if half <= 0.25 * math.pi:
        radius = max_range_m / (2.0 * math.cos(half))
        return radius, radius
    if half < 0.5 * math.pi:
        return max_range_m * math.cos(half), max_range_m * math.sin(half)
    return 0.0, max_range_m


def _pairs_in_range(
    xy: NDArray[np.float64],
    landmarks_xy: NDArray[np.float64],
    max_range_m: float,
    headings: NDArray[np.floating] | None = None,
    fov_deg: float | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """(point, landmark, distance, world angle) of every pair within ``max_range_m`` (and, with
    ``headings`` and ``fov_deg``, inside the point's camera cone), before any ray is cast.

    A cone's pairs are looked up within the smallest circle around it (:func:`_cone_cover`, a few
    micrometres wider), a third of the range disc for a 60 deg camera; range, distance and angle are
    then computed exactly as the range-disc search computes them (squared distance against the
    squared range, its square root), so both searches give the same pairs with the same values.
    """
    if headings is None or fov_deg is None:
        near = cKDTree(xy).sparse_distance_matrix(cKDTree(landmarks_xy), max_range_m, output_type="ndarray")
        point, landmark = near["i"].astype(np.int64), near["j"].astype(np.int64)
        distance = near["v"].astype(np.float64)
        delta = landmarks_xy[landmark] - xy[point]
        return point, landmark, distance, np.arctan2(delta[:, 1], delta[:, 0])
    heading = np.asarray(headings, dtype=np.float64).reshape(-1)
    offset, radius = _cone_cover(max_range_m, fov_deg)
    aimed = np.flatnonzero(np.isfinite(heading))  # a pose of no heading has no cone (and no pairs)
    centres = xy[aimed] + offset * np.column_stack([np.cos(heading[aimed]), np.sin(heading[aimed])])
    near = cKDTree(centres).sparse_distance_matrix(cKDTree(landmarks_xy), radius + 1e-6, output_type="ndarray")
    point, landmark = aimed[near["i"].astype(np.int64)], near["j"].astype(np.int64)
    gap = xy[point] - landmarks_xy[landmark]
    squared = gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1]
    in_range = squared <= max_range_m * max_range_m
    point, landmark, squared = point[in_range], landmark[in_range], squared[in_range]
    delta = landmarks_xy[landmark] - xy[point]
    angle = np.arctan2(delta[:, 1], delta[:, 0])
    relative = (angle - heading[point] + math.pi) % (2.0 * math.pi) - math.pi
    inside = np.abs(relative) <= 0.5 * math.radians(fov_deg)
    return point[inside], landmark[inside], np.sqrt(squared[inside]), angle[inside]


def _clear_of(
    xy: NDArray[np.float64],
    pairs: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]],
    occupancy_map: OccupancyMap,
    max_range_m: float,
    tolerance_m: float | None,
    unknown_blocks: bool,
) -> NDArray[np.bool_]:
    """Which (point, landmark, distance, angle) pairs have a clear line of sight: one ray per pair."""
    point, _, distance, angle = pairs
    if point.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    tol = default_tolerance(occupancy_map) if tolerance_m is None else float(tolerance_m)
    origins = np.column_stack([xy[point], angle])
    hit = occupancy_map.raycast(origins, np.zeros((origins.shape[0], 1)), max_range_m, unknown_blocks)[:, 0]
    clear: NDArray[np.bool_] = (hit >= distance - tol) | (distance <= tol)
    return clear


def unoccluded_pairs(
    xy: NDArray[np.floating],
    landmarks_xy: NDArray[np.floating],
    occupancy_map: OccupancyMap,
    max_range_m: float,
    tolerance_m: float | None = None,
    unknown_blocks: bool = False,
    headings: NDArray[np.floating] | None = None,
    fov_deg: float | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """(point, landmark, distance, world angle) of every pair within range with a clear line of sight.

    With ``headings`` (K,) and ``fov_deg``, only pairs inside each point's camera cone are kept, before
    any ray is cast (a camera pose sees a fraction of what lies around it). The pairs come in no
    particular order.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    landmarks_xy = np.asarray(landmarks_xy, dtype=np.float64).reshape(-1, 2)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    if xy.shape[0] == 0 or landmarks_xy.shape[0] == 0:
        return empty
    pairs = _pairs_in_range(xy, landmarks_xy, max_range_m, headings, fov_deg)
    if pairs[0].shape[0] == 0:
        return empty
    clear = _clear_of(xy, pairs, occupancy_map, max_range_m, tolerance_m, unknown_blocks)
    point, landmark, distance, angle = pairs
    return point[clear], landmark[clear], distance[clear], angle[clear]


def visible_landmarks(
    xy: NDArray[np.floating],
    heading_bins: int,
    landmarks_xy: NDArray[np.floating],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    max_range_m: float,
    tolerance_m: float | None = None,
    unknown_blocks: bool = False,
    mount: tuple[float, float, float] | None = None,
    cells: NDArray[np.integer] | None = None,
) -> VisibilityTable:
    """Landmarks inside the camera FOV, within ``max_range_m`` and not occluded, for every pose cell.

    Args:
        xy: (K, 2) lattice points; cell ``k * heading_bins + h`` looks along ``h * 2 pi / heading_bins``.
        heading_bins: headings per lattice point.
        landmarks_xy: (L, 2) landmark positions.
        occupancy_map: the map rays are cast in.
        fov_deg: full horizontal field of view; a landmark at exactly half of it still counts.
        max_range_m: r_max.
        tolerance_m: how close the ray must come to the landmark (default :func:`default_tolerance`).
        unknown_blocks: whether unknown map cells stop rays.
        mount: the camera's ``(x, y, yaw)`` in the robot frame (None: at the lattice point, looking along
            the heading); distances and bearings are then the camera's.
        cells: only these cells (numbered as above) are wanted (None: all): the table holds their
            entries only, the same as in the whole table, and no ray is cast for a (point, landmark)
            pair that no wanted cell's cone holds (``update-map`` recomputes a third of a store's cells).
    """
    wanted = None
    if cells is not None:
        wanted = np.zeros(np.asarray(xy).reshape(-1, 2).shape[0] * heading_bins, dtype=bool)
        wanted[np.asarray(cells, dtype=np.int64)] = True
    if mount is not None and any(abs(float(v)) > 0.0 for v in mount):
        return _visible_from_mount(
            xy,
            heading_bins,
            landmarks_xy,
            occupancy_map,
            fov_deg,
            max_range_m,
            tolerance_m,
            unknown_blocks,
            mount,
            wanted,
        )
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    landmarks_xy = np.asarray(landmarks_xy, dtype=np.float64).reshape(-1, 2)
    if xy.shape[0] == 0 or landmarks_xy.shape[0] == 0:
        return VisibilityTable(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    point, landmark, distance, angle = _pairs_in_range(xy, landmarks_xy, max_range_m)
    step = 2.0 * math.pi / heading_bins
    half = 0.5 * math.radians(fov_deg)
    eps = 1e-9

    def heading_runs(angle: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """First (unwrapped) heading bin whose cone holds each pair, and how many consecutive bins do."""
        lo = np.ceil((angle - half - eps) / step).astype(np.int64)
        hi = np.floor((angle + half + eps) / step).astype(np.int64)
        return lo, np.clip(hi - lo + 1, 0, heading_bins)

    if wanted is not None:  # drop the pairs no wanted cell's cone holds before casting their rays
        lo, count = heading_runs(angle)
        pair = np.repeat(np.arange(lo.shape[0]), count)
        offset = np.arange(pair.shape[0]) - np.repeat(np.cumsum(count) - count, count)
        wanted_entry = wanted[point[pair] * heading_bins + np.mod(lo[pair] + offset, heading_bins)]
        needed = np.bincount(pair[wanted_entry], minlength=lo.shape[0]) > 0
        point, landmark, distance, angle = point[needed], landmark[needed], distance[needed], angle[needed]
    clear = _clear_of(xy, (point, landmark, distance, angle), occupancy_map, max_range_m, tolerance_m, unknown_blocks)
    point, landmark, distance, angle = point[clear], landmark[clear], distance[clear], angle[clear]
    lo, count = heading_runs(angle)
    total = int(count.sum())
    pair = np.repeat(np.arange(point.shape[0]), count)
    offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    bins_unwrapped = np.repeat(lo, count) + offset
    heading = np.mod(bins_unwrapped, heading_bins)
    relative = angle[pair] - bins_unwrapped * step
    relative = (relative + math.pi) % (2.0 * math.pi) - math.pi
    cell = point[pair] * heading_bins + heading
    landmark, distance = landmark[pair], distance[pair]
    if wanted is not None:
        keep = wanted[cell]
        cell, landmark, distance, relative = cell[keep], landmark[keep], distance[keep], relative[keep]
    order = np.lexsort((landmark, distance, cell))
    return VisibilityTable(cell[order], landmark[order], distance[order], relative[order])


def _visible_from_mount(
    xy: NDArray[np.floating],
    heading_bins: int,
    landmarks_xy: NDArray[np.floating],
    occupancy_map: OccupancyMap,
    fov_deg: float,
    max_range_m: float,
    tolerance_m: float | None,
    unknown_blocks: bool,
    mount: tuple[float, float, float],
    wanted: NDArray[np.bool_] | None = None,
) -> VisibilityTable:
    """:func:`visible_landmarks` for a camera at ``mount``: one raycast per heading bin, from the camera
    (only from the points whose cell of that heading is ``wanted``, when given)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    mx, my, myaw = (float(v) for v in mount)
    half = 0.5 * math.radians(fov_deg)
    parts: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]] = []
    for h in range(heading_bins):
        heading = h * 2.0 * math.pi / heading_bins
        c, s = math.cos(heading), math.sin(heading)
        points = np.arange(xy.shape[0]) if wanted is None else np.flatnonzero(wanted[h::heading_bins])
        camera_xy = xy[points] + np.array([c * mx - s * my, s * mx + c * my])
        point, landmark, distance, angle = unoccluded_pairs(
            camera_xy, landmarks_xy, occupancy_map, max_range_m, tolerance_m, unknown_blocks
        )
        point = points[point]
        relative = (angle - heading - myaw + math.pi) % (2.0 * math.pi) - math.pi
        inside = np.abs(relative) <= half + 1e-9
        parts.append((point[inside] * heading_bins + h, landmark[inside], distance[inside], relative[inside]))
    cell, landmark, distance, bearing = (np.concatenate([p[i] for p in parts]) for i in range(4))
    order = np.lexsort((landmark, distance, cell))
    return VisibilityTable(
        cell[order].astype(np.int64), landmark[order].astype(np.int64), distance[order], bearing[order]
    )
