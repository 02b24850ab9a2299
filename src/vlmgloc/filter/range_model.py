"""The likelihood field range model (Probabilistic Robotics 6.4), all particles in one call.

Per beam ``p = z_hit * exp(-d^2 / (2 sigma_hit^2)) + z_rand / range_max`` where ``d`` is the map's
distance field (clipped at ``max_distance_m``) at the beam endpoint; endpoints off the map get
``z_rand / range_max`` only; NaN and max-range beams have no endpoint, and count only where the scan
keeps them (``range_model.no_returns``): a ray that met nothing within range costs each particle that
puts a mapped obstacle on it (:meth:`LikelihoodField.no_return_log_likelihood`). The per-cell log likelihood is
precomputed once per ``range_max`` and field as a float32 table, so the compiled kernel only
transforms endpoints, indexes cells and adds.

The classic field is 0 anywhere inside an occupied region, so an endpoint pushed *into* a thick
obstacle costs nothing while one left short of it is penalized. With a lidar sweep the two sides
cancel; with a forward depth camera (beams narrower than 180 deg) they do not, and the filter's pose
slides forward until the endpoints sink into what lies ahead. ``range_model.field`` chooses: the surface
field (the distance to the obstacle surface, inside obstacles too), the classic one, or ``auto``
(surface for one-sided scans). Two aggregations come out of the same pass:

* ``log_likelihood``: ``sum_b log p_b`` (the textbook product of beams, used with an exponent beta);
* ``amcl_weight``: ``1 + sum_b p_b^3`` (the ad-hoc combination ROS / Nav2 amcl multiply weights by).

Beam skipping (nav2 amcl's ``do_beamskip``, ``range_model.beam_skip``): the field has no term for an
obstacle the map lacks (a person, a moved shelf, a restocked display), and a beam ending on one pulls
the cloud towards any pose where that endpoint happens to lie near some mapped wall. Once the cloud
holds one tight mode, :meth:`LikelihoodField.beam_mask` keeps only the beams whose endpoints lie within
``beam_skip_distance`` of an obstacle for more than ``beam_skip_threshold`` of the particles; when
``beam_skip_error_threshold`` of the beams or more would go, the mode itself is suspect and every beam
counts.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import RangeModelConfig
from vlmgloc.errors import LocalizationError
from vlmgloc.maps import OccupancyMap

__all__ = ["ScanLike", "PreparedScan", "RangeLikelihood", "LikelihoodField", "is_one_sided"]


@runtime_checkable
class ScanLike(Protocol):
    """What :meth:`PreparedScan.from_scan` reads of a ``vlmgloc.data.Scan`` (the filter does not import data)."""

    range_min: float
    range_max: float

    def ranges_array(self) -> NDArray[np.float64]: ...

    def angles(self) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class PreparedScan:
    """A scan reduced to its usable beams: endpoints in the robot frame.

    A scan taken by a sensor mounted at ``mount = (x, y, yaw)`` in the robot frame (a lidar ahead of
    ``base_link``) has its endpoints moved by that pose once here, so the per-particle kernel is the
    same for every mount.

    Attributes:
        ranges: (B,) metres, all finite and below ``range_max``.
        angles: (B,) beam angles relative to the robot heading (sensor angle + mount yaw).
        range_max: the sensor's maximum range (sets the z_rand density).
        local_xy: (B, 2) beam endpoints in the robot frame.
        one_sided: the sensor's beams (all of them, returns or not) point into one open half-plane: the
            largest gap between beam directions exceeds 180 deg. A forward camera's depth row is; a
            180 deg front lidar and a 360 deg sweep are not. Moving a one-sided scan forward pushes all
            its endpoints into what lies ahead at once (see ``range_model.field``).
        free_angles: (F,) angles (as ``angles``) of the beams that saw nothing within ``range_max``,
            kept only when asked for (``range_model.no_returns``); empty otherwise.
        sensor_xy: the sensor's position in the robot frame (where the no-return rays start).
        range_min: the sensor's minimum range (an obstacle closer than this returns nothing either).
    """

    ranges: NDArray[np.float64]
    angles: NDArray[np.float64]
    range_max: float
    local_xy: NDArray[np.float64]
    one_sided: bool = False
    free_angles: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    sensor_xy: tuple[float, float] = (0.0, 0.0)
    range_min: float = 0.0

    @classmethod
    def from_arrays(
        cls,
        ranges: NDArray[np.float64],
        angles: NDArray[np.float64],
        range_max: float,
        range_min: float = 0.0,
        max_beams: int | None = None,
        mount: tuple[float, float, float] | None = None,
        no_return: NDArray[np.bool_] | None = None,
        max_no_returns: int | None = None,
    ) -> PreparedScan:
        """Keep beams with ``range_min <= r < range_max`` (NaN = no return), then ``max_beams`` of them
        evenly spaced over the kept beams (so a scan with many no-returns still uses ``max_beams``);
        ``mount`` is the sensor's ``(x, y, yaw)`` in the robot frame (None: at the robot's origin).
        ``no_return`` (B,) marks the beams that saw nothing within ``range_max``; up to ``max_no_returns``
        of them, evenly spaced, are kept as ``free_angles`` (None: none kept)."""
        ranges = np.asarray(ranges, dtype=np.float64)
        angles = np.asarray(angles, dtype=np.float64)
        if ranges.shape != angles.shape:
            raise LocalizationError(f"scan has {ranges.size} ranges but {angles.size} angles")
        if not np.isfinite(range_max) or range_max <= 0:
            raise LocalizationError(f"scan range_max must be a positive number, got {range_max}")
        with np.errstate(invalid="ignore"):
            valid = _evenly(
                np.flatnonzero(np.isfinite(ranges) & (ranges >= range_min) & (ranges < range_max)), max_beams
            )
        r, a = ranges[valid], angles[valid]
        mx, my, myaw = (0.0, 0.0, 0.0) if mount is None else (float(v) for v in mount)
        if not (math.isfinite(mx) and math.isfinite(my) and math.isfinite(myaw)):
            raise LocalizationError(f"scan mount must be three finite numbers, got {mount}")
        a = a + myaw
        local = np.column_stack([mx + r * np.cos(a), my + r * np.sin(a)])
        free = np.zeros(0)
        if no_return is not None:
            no_return = np.asarray(no_return, dtype=bool)
            if no_return.shape != angles.shape:
                raise LocalizationError(f"scan has {angles.size} angles but {no_return.size} no-return flags")
            free = angles[_evenly(np.flatnonzero(no_return & np.isfinite(angles)), max_no_returns)] + myaw
        return cls(
            r, a, float(range_max), np.ascontiguousarray(local), is_one_sided(angles), free, (mx, my), float(range_min)
        )

    @classmethod
    def from_scan(
        cls, scan: ScanLike, max_beams: int | None = None, no_returns: bool = False, max_no_returns: int | None = None
    ) -> PreparedScan:
        """From a ``vlmgloc.data.Scan`` (its ``ranges_array`` already marks no-returns as NaN; its
        ``mount``, when set, places the sensor on the robot); ``no_returns``: keep up to
        ``max_no_returns`` of its no-return beams (``Scan.no_return_mask``) as ``free_angles``."""
        mask = scan.no_return_mask() if no_returns and hasattr(scan, "no_return_mask") else None
        return cls.from_arrays(
            scan.ranges_array(),
            scan.angles(),
            scan.range_max,
            scan.range_min,
            max_beams,
            getattr(scan, "mount", None),
            mask,
            max_no_returns,
        )

    @property
    def n_beams(self) -> int:
        """Beams with a return (the likelihood field scores their endpoints)."""
        return int(len(self.ranges))

    @property
    def n_free(self) -> int:
        """No-return beams kept (their rays are checked against the map)."""
        return int(len(self.free_angles))

    @property
    def n_judged(self) -> int:
        """Every beam a particle is scored on: returns and kept no-returns."""
        return self.n_beams + self.n_free


def _evenly(indices: NDArray[np.int64], limit: int | None) -> NDArray[np.int64]:
    """At most ``limit`` of ``indices``, evenly spaced over them."""
    if limit is not None and len(indices) > limit:
        return indices[np.round(np.linspace(0, len(indices) - 1, limit)).astype(np.int64)]
    return indices


def is_one_sided(angles: NDArray[np.float64]) -> bool:
    """Whether beam directions leave a gap of more than 180 deg (1e-6 rad tolerance: a 180 deg lidar
    whose end beams are exactly opposite is not one-sided)."""
    finite = angles[np.isfinite(angles)]
    if len(finite) < 2:
        return len(finite) == 1
    directions = np.sort(np.mod(finite, 2.0 * np.pi))
    gaps = np.diff(np.concatenate([directions, directions[:1] + 2.0 * np.pi]))
    return bool(gaps.max() > np.pi + 1e-6)


@dataclass(frozen=True)
class RangeLikelihood:
    """Per-particle results of one scan.

    Attributes:
        log_likelihood: (N,) sum over beams of log p (None when not asked for).
        amcl_weight: (N,) ``1 + sum p^3``, ROS amcl's combination (None when not asked for).
        n_beams: beams used (after beam skipping: the kept ones), no-return beams included.
    """

    log_likelihood: NDArray[np.float64] | None
    amcl_weight: NDArray[np.float64] | None
    n_beams: int

    def log_likelihoods(self) -> NDArray[np.float64]:
        """``log_likelihood``, which the caller asked for (an error if it did not)."""
        if self.log_likelihood is None:
            raise ValueError("the log likelihood was not computed (evaluate(..., log_likelihood=True))")
        return self.log_likelihood

    def amcl_weights(self) -> NDArray[np.float64]:
        """``amcl_weight``, which the caller asked for (an error if it did not)."""
        if self.amcl_weight is None:
            raise ValueError("the AMCL weight was not computed (evaluate(..., amcl_weight=True))")
        return self.amcl_weight


@numba.njit(cache=True, fastmath=True, nogil=True, inline="always")
def _pose_in_cells(
    poses: NDArray[np.float64],
    i: int,
    ox: float,
    oy: float,
    cos_yaw: float,
    sin_yaw: float,
    yaw: float,
    inv_res: float,
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """Particle ``i``'s position in (fractional) grid cells and the cosine and sine of its heading in the grid."""
    dx = poses[i, 0] - ox
    dy = poses[i, 1] - oy
    theta = poses[i, 2] - yaw
    x0 = (cos_yaw * dx + sin_yaw * dy) * inv_res
    y0 = (-sin_yaw * dx + cos_yaw * dy) * inv_res
    return x0, y0, math.cos(theta), math.sin(theta)


@numba.njit(cache=True, fastmath=True, nogil=True, inline="always")
def _endpoint_cell(
    x0: float, y0: float, c: float, s: float, local_x: float, local_y: float, height: int, width: int
) -> tuple[int, int]:  # pragma: no cover - compiled
    """(row, col) of a beam endpoint given in cells in the robot frame, or (-1, -1) off the grid."""
    ex = x0 + c * local_x - s * local_y
    ey = y0 + s * local_x + c * local_y
    if ex >= 0.0 and ey >= 0.0:
        col = int(ex)
        row = int(ey)
        if col < width and row < height:
            return row, col
    return -1, -1


@numba.njit(cache=True, fastmath=True, nogil=True)
def _field_kernel(
    poses: NDArray[np.float64],
    ox: float,
    oy: float,
    cos_yaw: float,
    sin_yaw: float,
    yaw: float,
    inv_res: float,
    local_x: NDArray[np.float64],
    local_y: NDArray[np.float64],
    table: NDArray[np.float32],
    off_value: float,
    cubed: bool,
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """Sum of ``table`` (log p, or p^3 when ``cubed``) over beam endpoints, per particle."""
    n = poses.shape[0]
    b = local_x.shape[0]
    height, width = table.shape
    out = np.empty(n, dtype=np.float64)
    for i in range(n):
        x0, y0, c, s = _pose_in_cells(poses, i, ox, oy, cos_yaw, sin_yaw, yaw, inv_res)
        acc = 1.0 if cubed else 0.0
        for j in range(b):
            row, col = _endpoint_cell(x0, y0, c, s, local_x[j], local_y[j], height, width)
            acc += off_value if row < 0 else table[row, col]
        out[i] = acc
    return out


@numba.njit(cache=True, fastmath=True, nogil=True)
def _near_count_kernel(
    poses: NDArray[np.float64],
    ox: float,
    oy: float,
    cos_yaw: float,
    sin_yaw: float,
    yaw: float,
    inv_res: float,
    local_x: NDArray[np.float64],
    local_y: NDArray[np.float64],
    near: NDArray[np.bool_],
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    """Per beam, how many particles put its endpoint on a ``near`` cell (off the map: not near)."""
    n = poses.shape[0]
    b = local_x.shape[0]
    height, width = near.shape
    counts = np.zeros(b, dtype=np.int64)
    for i in range(n):
        x0, y0, c, s = _pose_in_cells(poses, i, ox, oy, cos_yaw, sin_yaw, yaw, inv_res)
        for j in range(b):
            row, col = _endpoint_cell(x0, y0, c, s, local_x[j], local_y[j], height, width)
            if row >= 0 and near[row, col]:
                counts[j] += 1
    return counts


_Tables = tuple[NDArray[np.float32], NDArray[np.float32], float, float]
_SHARED_TABLES: weakref.WeakKeyDictionary[OccupancyMap, dict[tuple[float, ...], _Tables]] = weakref.WeakKeyDictionary()
"""Per-beam lookup tables of each map, shared by every field on it: one localizer per run of an
evaluation would otherwise rebuild them (a 6,000 m² store's map: 0.2 s, inside the first filter step)."""


def _sensor_poses(poses: NDArray[np.float64], scan: PreparedScan) -> NDArray[np.float64]:
    """(N, 3) where ``scan``'s sensor is for each robot pose (N, 3): its ``sensor_xy`` in the robot frame."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    sx, sy = scan.sensor_xy
    return np.column_stack([poses[:, 0] + c * sx - s * sy, poses[:, 1] + s * sx + c * sy, poses[:, 2]])


class LikelihoodField:
    """The map's likelihood field for one range model configuration.

    Args:
        occupancy_map: the prior map (its surface or obstacle distance field, per ``config.field``,
            clipped at ``max_distance_m``).
        config: sigma_hit, z_hit, z_rand, max_distance_m, field, beam_log_likelihood_floor, beam_skip*.
    """

    def __init__(self, occupancy_map: OccupancyMap, config: RangeModelConfig):
        self.map = occupancy_map
        self.config = config
        self._tables = _SHARED_TABLES.setdefault(occupancy_map, {})
        self._near: dict[tuple[object, ...], NDArray[np.bool_]] = {}
        # the distance fields this model may score on, now rather than at the first scan (they are
        # cached on the map: 0.7 s each for a 6,000 m2 store)
        if config.field != "surface":
            _ = occupancy_map.distance_field
        if config.field != "obstacle":
            _ = occupancy_map.surface_distance_field
        ox, oy, yaw = occupancy_map.origin
        self._origin = (float(ox), float(oy), float(yaw), float(np.cos(yaw)), float(np.sin(yaw)))
        self._scan_cache: tuple[PreparedScan, NDArray[np.float64], NDArray[np.float64], _Tables] | None = None

    def uses_surface(self, scan: PreparedScan) -> bool:
        """Whether ``scan`` is scored on the surface distance field (``config.field``; auto: one-sided scans)."""
        if self.config.field == "auto":
            return scan.one_sided
        return self.config.field == "surface"

    @cached_property
    def obstacle_distance(self) -> NDArray[np.float32]:
        """The classic field: metres to the nearest occupied cell, clipped at ``max_distance_m``."""
        return self._clipped(self.map.distance_field)

    @cached_property
    def surface_distance(self) -> NDArray[np.float32]:
        """Metres to the nearest obstacle surface (inside obstacles too), clipped at ``max_distance_m``."""
        return self._clipped(self.map.surface_distance_field)

    def _clipped(self, field: NDArray[np.float32]) -> NDArray[np.float32]:
        limit = self.config.max_distance_m
        return np.minimum(np.nan_to_num(np.asarray(field, dtype=np.float32), posinf=limit), limit).astype(np.float32)

    def beam_probability(self, distance: NDArray[np.floating[Any]] | float, range_max: float) -> NDArray[np.float64]:
        """``p`` of a beam whose endpoint lies ``distance`` metres from the nearest obstacle."""
        cfg = self.config
        d = np.minimum(np.asarray(distance, dtype=np.float64), cfg.max_distance_m)
        return cfg.z_hit * np.exp(-(d * d) / (2.0 * cfg.sigma_hit**2)) + cfg.z_rand / range_max

    def _tables_for(
        self, range_max: float, surface: bool
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], float, float]:
        cfg = self.config
        key = (
            range_max,
            surface,
            cfg.sigma_hit,
            cfg.z_hit,
            cfg.z_rand,
            cfg.max_distance_m,
            cfg.beam_log_likelihood_floor,
        )
        cached = self._tables.get(key)
        if cached is None:
            p = self.beam_probability(self.surface_distance if surface else self.obstacle_distance, range_max)
            floor = self.config.beam_log_likelihood_floor
            log_table = np.maximum(np.log(p), floor).astype(np.float32)
            cube_table = (p**3).astype(np.float32)
            off = self.config.z_rand / range_max
            off_log = float(max(np.log(off), floor)) if off > 0 else floor
            cached = (log_table, cube_table, off_log, float(off**3))
            self._tables[key] = cached
        return cached

    def evaluate(
        self,
        poses: NDArray[np.float64],
        scan: PreparedScan,
        log_likelihood: bool = True,
        amcl_weight: bool = False,
        beams: NDArray[np.bool_] | None = None,
    ) -> RangeLikelihood:
        """Score every particle pose (N, 3) against one prepared scan.

        Only the requested aggregations are computed (each is one pass over N x B endpoints);
        the other comes back as None. ``beams`` (B,) keeps only those beams (:meth:`beam_mask`).
        """
        n = len(poses)
        ox, oy, yaw, cy, sy = self._origin
        inv = 1.0 / self.map.resolution
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        lx, ly, (log_table, cube_table, off_log, off_cube) = self._scan_setup(scan, inv)
        if beams is not None:
            lx, ly = np.ascontiguousarray(lx[beams]), np.ascontiguousarray(ly[beams])
        free = log_likelihood and scan.n_free > 0
        if len(lx) == 0 and not free:
            return RangeLikelihood(np.zeros(n) if log_likelihood else None, np.ones(n) if amcl_weight else None, 0)
        log_sum = (
            _field_kernel(poses, ox, oy, cy, sy, yaw, inv, lx, ly, log_table, off_log, False)
            if log_likelihood and len(lx)
            else (np.zeros(n) if log_likelihood else None)
        )
        if free and log_sum is not None:
            log_sum += self.no_return_log_likelihood(poses, scan)
        cube_sum = (
            _field_kernel(poses, ox, oy, cy, sy, yaw, inv, lx, ly, cube_table, off_cube, True) if amcl_weight else None
        )
        return RangeLikelihood(log_sum, cube_sum, len(lx) + (scan.n_free if free else 0))

    def no_return_log_likelihood(self, poses: NDArray[np.float64], scan: PreparedScan) -> NDArray[np.float64]:
        """(N,) the no-return beams' term: ``log(no_return_probability)`` for each of ``scan``'s
        no-return beams whose ray, from ``range_min`` to ``2 sigma_hit`` short of ``range_max``, meets an
        occupied map cell from the particle's pose (the sensor should have seen it); 0 for a free ray.

        The likelihood field scores endpoints only, so a scan that returns nothing (a depth camera
        facing an open hall) would say nothing at all; its rays still rule out every pose that puts a
        mapped wall in front of the sensor. Unknown cells and the map's edge do not count as obstacles.
        """
        probability = self.config.no_return_probability
        reach = scan.range_max - 2.0 * self.config.sigma_hit
        if scan.n_free == 0 or reach <= scan.range_min or len(poses) == 0:
            return np.zeros(len(poses))
        hit = self.map.raycast(_sensor_poses(np.asarray(poses, dtype=np.float64), scan), scan.free_angles, reach)
        blocked = (hit >= scan.range_min) & (hit < reach - 0.5 * self.map.resolution)
        return math.log(probability) * np.count_nonzero(blocked, axis=1).astype(np.float64)

    def see_through_share(self, pose: NDArray[np.float64], scan: PreparedScan, margin_m: float) -> float:
        """The share of ``scan``'s judged beams that see through the map at ``pose``: the ray from the
        sensor meets a mapped obstacle more than ``margin_m`` short of ``range_max``, yet the beam ends more
        than ``margin_m`` beyond it. A no-return beam ends at ``range_max`` and counts only where that
        obstacle lies beyond ``range_min`` (a nearer one returns nothing either); a return beyond an
        obstacle nearer than ``range_min`` passed it all the same.

        The likelihood field scores how near an endpoint lies to *some* obstacle, so an endpoint behind a
        thin wall, or inside a shelf the map outlines, can fit well at a wrong pose; a beam cannot pass
        through a wall at the right one. A beam that ends short of the map (a person, a cart, furniture
        the map lacks) is no evidence against the pose and does not count. 0.0 for a scan with no beams.
        """
        if scan.n_judged == 0:
            return 0.0
        sensor = _sensor_poses(np.asarray(pose, dtype=np.float64).reshape(1, 3), scan)[0]
        expected = self.map.raycast(sensor, np.concatenate([scan.angles, scan.free_angles]), scan.range_max)
        measured = np.concatenate([scan.ranges, np.full(scan.n_free, scan.range_max)])
        wall = expected < scan.range_max - margin_m
        wall[scan.n_beams :] &= expected[scan.n_beams :] >= scan.range_min
        return float(np.count_nonzero(wall & (measured > expected + margin_m))) / scan.n_judged

    def beam_mask(self, poses: NDArray[np.float64], scan: PreparedScan) -> NDArray[np.bool_] | None:
        """The beams worth scoring for a cloud of ``poses`` (nav2 amcl's beam skipping), or None for all.

        A beam is kept when more than ``beam_skip_threshold`` of the poses put its endpoint within
        ``beam_skip_distance`` of an obstacle; None when every beam is kept, or when at least
        ``beam_skip_error_threshold`` of them would be skipped (then the cloud, not the beams, is wrong).
        """
        cfg = self.config
        if scan.n_beams == 0 or len(poses) == 0:
            return None
        ox, oy, yaw, cy, sy = self._origin
        inv = 1.0 / self.map.resolution
        lx, ly, _ = self._scan_setup(scan, inv)
        near = self._near_table(self.uses_surface(scan))
        counts = _near_count_kernel(
            np.ascontiguousarray(poses, dtype=np.float64), ox, oy, cy, sy, yaw, inv, lx, ly, near
        )
        keep = counts > cfg.beam_skip_threshold * len(poses)
        skipped = int(scan.n_beams - np.count_nonzero(keep))
        if skipped == 0 or skipped >= cfg.beam_skip_error_threshold * scan.n_beams:
            return None
        return keep

    def _near_table(self, surface: bool) -> NDArray[np.bool_]:
        """Cells within ``beam_skip_distance`` of an obstacle, on the field the scan is scored on."""
        key = ("near", surface, self.config.beam_skip_distance, self.config.max_distance_m)
        table = self._near.get(key)
        if table is None:
            table = (self.surface_distance if surface else self.obstacle_distance) < self.config.beam_skip_distance
            self._near[key] = table
        return table

    def _scan_setup(
        self, scan: PreparedScan, inv_res: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], _Tables]:
        """The scan's endpoints in cells and its tables, kept for the last scan (a step scores one scan
        more than once: the recovery monitor's health check, then the range update)."""
        cached = self._scan_cache
        if cached is not None and cached[0] is scan:
            return cached[1], cached[2], cached[3]
        lx = np.ascontiguousarray(scan.local_xy[:, 0] * inv_res)
        ly = np.ascontiguousarray(scan.local_xy[:, 1] * inv_res)
        tables = self._tables_for(scan.range_max, self.uses_surface(scan))
        self._scan_cache = (scan, lx, ly, tables)
        return lx, ly, tables
