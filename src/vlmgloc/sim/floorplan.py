"""Simulated worlds on a real building map (``vlmgloc simulate --floorplan MAP.yaml``).

The map's occupied cells are the structure (walls, racks, pillars) and its unknown cells the outside;
the published map keeps the input map's frame, origin and extent. The objects come from the domain's
own vocabulary, so the simulated VLM, the month-later change and the change series treat them as in
the procedural worlds:

* lab (:class:`~vlmgloc.sim.lab.LabBuilder`, :mod:`vlmgloc.sim.lab_vocab`): wall items (whiteboards,
  windows, posters, room signs, extinguishers, doors...) on straight stretches of structure that face
  the free space a robot drives in, furniture standing against walls (cabinets, bookshelves, bins,
  bikes), often in rows of identical units, and desk islands and meeting tables in open areas with
  room to walk around them, all islands of one building furnished alike;
* grocery (:func:`~vlmgloc.sim.grocery.stock_shelves`): the long straight sides of elongated obstacles
  (racks) are shelf faces cut into category sections, their short ends end caps, so aisles look alike
  to the lidar and differ in products.

The waypoint graph samples the free space with clearance (a Poisson-disk set, the widest places
first), joins pairs whose straight segment stays clear, thins the edges to a relative neighbourhood
graph (an edge goes only when a path of two shorter clear edges joins its ends, so nothing is
disconnected) and keeps the largest connected part.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from vlmgloc.categories import Domain
from vlmgloc.errors import ConfigError, MapError
from vlmgloc.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, load_map
from vlmgloc.sim.config import FloorplanConfig, LabWorldConfig, SimConfig
from vlmgloc.sim.grocery import ShelfFace, stock_shelves
from vlmgloc.sim.lab import POSTER_TITLES, ROOM_NAMES, ROOM_TYPES, LabBuilder, _copy
from vlmgloc.sim.lab_vocab import MODELS, PERSON_NAMES, draw_attributes
from vlmgloc.sim.world import World, WorldObject, footprint_cells

__all__ = ["load_floorplan", "resample_map", "make_floorplan_world", "FreeSpace", "waypoint_graph"]

log = logging.getLogger(__name__)

FLOOR_OBJECT_RADIUS_M = 0.3
"""Waypoints keep clear of floor objects a lidar does not see (chairs, plants) by this radius."""


def load_floorplan(path: str | Path, resolution_m: float | None = None) -> OccupancyMap:
    """A ROS map_server map as a simulator structure: cells made free / occupied / unknown, resampled to
    ``resolution_m`` when the map is finer; :class:`MapError` naming the file when it cannot be used."""
    path = Path(path)
    if not path.is_file():
        raise MapError("floor plan map YAML not found", path=path)
    occ = load_map(path)
    if abs(occ.origin[2]) > 1e-9:
        raise MapError(f"the map's origin is rotated (yaw {occ.origin[2]:g} rad); a floor plan needs yaw 0", path=path)
    grid = np.where(occ.occupied_mask, OCCUPIED, np.where(occ.free_mask, FREE, UNKNOWN)).astype(np.int8)
    occ = OccupancyMap(grid, occ.resolution, occ.origin, source=str(path))
    if resolution_m is not None and resolution_m > occ.resolution * (1.0 + 1e-9):
        occ = resample_map(occ, resolution_m)
    elif resolution_m is not None and resolution_m < occ.resolution * (1.0 - 1e-9):
        log.warning(
            "%s: the map's %g m cells are coarser than floorplan.resolution_m %g: kept as they are",
            path,
            occ.resolution,
            resolution_m,
        )
    if not occ.free_mask.any():
        raise MapError("the map has no free cells", path=path)
    return occ


def resample_map(occ: OccupancyMap, resolution: float) -> OccupancyMap:
    """``occ`` on coarser cells over the same origin and extent: a cell is occupied when any finer cell
    centred in it is, else free when any is, else unknown (thin walls survive)."""
    if resolution < occ.resolution:
        raise ConfigError(f"cannot resample a {occ.resolution:g} m map to finer {resolution:g} m cells")
    scale = occ.resolution / resolution
    height = int(math.ceil(occ.height * scale - 1e-9))
    width = int(math.ceil(occ.width * scale - 1e-9))
    rows = np.floor((np.arange(occ.height) + 0.5) * scale).astype(np.int64)
    cols = np.floor((np.arange(occ.width) + 0.5) * scale).astype(np.int64)
    rank = np.zeros(occ.grid.shape, dtype=np.int8)
    rank[occ.free_mask] = 1
    rank[occ.occupied_mask] = 2
    coarse = np.zeros((height, width), dtype=np.int8)
    np.maximum.at(coarse, (rows[:, None], cols[None, :]), rank)
    grid = np.select([coarse == 2, coarse == 1], [OCCUPIED, FREE], UNKNOWN).astype(np.int8)
    return OccupancyMap(grid, resolution, occ.origin, source=occ.source)


@dataclass
class FreeSpace:
    """What placement reads off a structure grid (arrays (H, W), row 0 = lowest y).

    Attributes:
        occ: the grid (structure, or structure plus what was placed so far).
        clearance: metres from each cell centre to the nearest blocking (occupied or unknown) cell.
        reachable: free cells of the connected free space that holds the largest part a robot passes
            keeping ``min_clearance``: where the robot drives and looks from.
        drive_area_m2: area of that largest passable part.
    """

    occ: OccupancyMap
    clearance: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    drive_area_m2: float

    @cached_property
    def normal(self) -> NDArray[np.float64]:
        """(H, W, 2) unit direction away from the nearest structure (the gradient of the smoothed
        clearance), zero where the clearance is flat."""
        gy, gx = np.gradient(ndimage.gaussian_filter(self.clearance, 1.5))
        norm = np.hypot(gx, gy)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(norm[..., None] > 1e-6, np.stack([gx, gy], axis=-1) / norm[..., None], 0.0)

    @classmethod
    def of(cls, occ: OccupancyMap, min_clearance: float, blocked: NDArray[np.bool_] | None = None) -> FreeSpace:
        """Analyse ``occ`` (plus ``blocked`` cells, e.g. furniture) for a robot that passes where it keeps
        ``min_clearance`` (the waypoint edges' clearance: a doorway is passable, a gap behind a rack not)."""
        blocking = occ.occupied_mask | occ.unknown_mask
        if blocked is not None:
            blocking = blocking | blocked
        if not blocking.any():
            raise ConfigError("the map has no structure (no occupied or unknown cell)", path=occ.source)
        clearance = ndimage.distance_transform_edt(~blocking) * occ.resolution
        free = occ.free_mask & ~blocking
        clear = free & (clearance >= min_clearance)
        labels, n = ndimage.label(clear, structure=np.ones((3, 3)))
        if n == 0:
            return cls(occ, clearance, np.zeros_like(free), 0.0)
        sizes = np.bincount(labels.ravel())[1:]
        biggest = int(np.argmax(sizes)) + 1
        free_labels, _ = ndimage.label(free)
        home = int(np.bincount(free_labels[labels == biggest]).argmax())
        reachable = free_labels == home
        return cls(occ, clearance, reachable, float(sizes[biggest - 1]) * occ.resolution**2)

    def cells(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """(rows, cols, inside) of world points ``(..., 2)`` (indices clipped to the grid)."""
        cells = self.occ.world_to_cell(xy)
        inside = self.occ.in_bounds(cells)
        cols = np.clip(cells[..., 0], 0, self.occ.width - 1)
        rows = np.clip(cells[..., 1], 0, self.occ.height - 1)
        return rows, cols, inside

    def clearance_at(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clearance at world points (0 off the map)."""
        rows, cols, inside = self.cells(xy)
        return np.where(inside, self.clearance[rows, cols], 0.0)

    def reachable_at(self, xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        rows, cols, inside = self.cells(xy)
        return inside & self.reachable[rows, cols]


# --------------------------------------------------------------------------- surfaces


def _boundary(space: FreeSpace) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(surface points (K, 2), unit normals (K, 2)) of reachable free cells touching structure."""
    res = space.occ.resolution
    touching = space.reachable & (space.clearance <= 1.5 * res)
    rows, cols = np.nonzero(touching)
    normals = space.normal[rows, cols]
    ok = np.hypot(normals[:, 0], normals[:, 1]) > 0.5
    rows, cols, normals = rows[ok], cols[ok], normals[ok]
    centres = space.occ.cell_to_world(np.stack([cols, rows], axis=-1))
    surface = centres - (space.clearance[rows, cols] - 0.5 * res)[:, None] * normals
    return surface, normals


def _flat(
    space: FreeSpace,
    surface: NDArray[np.float64],
    normals: NDArray[np.float64],
    half_width: float | NDArray[np.float64],
) -> NDArray[np.bool_]:
    """True where a straight surface ``2 * half_width`` long (one width, or one per point) lies under each
    point (structure within a cell and a half all along) and the robot's free space opens in front of it."""
    res = space.occ.resolution
    tangents = np.stack([-normals[:, 1], normals[:, 0]], axis=-1)
    half = np.broadcast_to(np.asarray(half_width, dtype=np.float64), (len(surface),))
    steps = np.linspace(-1.0, 1.0, 25)[None, :] * half[:, None]  # <= 0.1 m apart up to 2.4 m wide
    along = surface[:, None, :] + steps[:, :, None] * tangents[:, None, :]
    front = along + 0.12 * normals[:, None, :]
    far = surface + 0.6 * normals
    return (
        (space.clearance_at(along) <= 1.5 * res).all(axis=1)
        & (space.clearance_at(front) >= 0.08).all(axis=1)
        & (space.clearance_at(far) >= 0.3)
        & space.reachable_at(far)
    )


def _building_yaw(normals: NDArray[np.float64]) -> float:
    """The building's wall direction (modulo 90 degrees) from the surface normals."""
    if len(normals) == 0:
        return 0.0
    angle = 4.0 * np.arctan2(normals[:, 1], normals[:, 0])
    return float(math.atan2(float(np.sin(angle).sum()), float(np.cos(angle).sum())) / 4.0)


def _rect_points(
    centre: NDArray[np.float64], yaw: float, length: float, depth: float, step: float = 0.15
) -> NDArray[np.float64]:
    """A grid of points over the rectangle ``length`` x ``depth`` centred at ``centre`` rotated by ``yaw``."""
    u = np.linspace(-0.5 * length, 0.5 * length, max(2, int(math.ceil(length / step)) + 1))
    v = np.linspace(-0.5 * depth, 0.5 * depth, max(2, int(math.ceil(depth / step)) + 1))
    uu, vv = np.meshgrid(u, v)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([centre[0] + c * uu - s * vv, centre[1] + s * uu + c * vv], axis=-1).reshape(-1, 2)


def _angle(v: NDArray[np.float64]) -> float:
    return float(math.atan2(float(v[1]), float(v[0])))


# --------------------------------------------------------------------------- lab


@dataclass(frozen=True)
class _WallKind:
    """A class that goes on (``depth == 0``) or stands against (``depth > 0``, a footprint) a wall."""

    cls: str
    weight: float
    z: tuple[float, float]
    width: float
    depth: float = 0.0
    perm: str = "S"
    row: tuple[int, int] = (1, 1)
    model: int | None = None


WALL_KINDS = (
    _WallKind("whiteboard", 2.0, (0.9, 2.0), 1.8),
    _WallKind("window", 1.5, (0.9, 2.2), 1.4, row=(1, 4)),
    _WallKind("banner", 1.5, (1.0, 2.0), 0.9, perm="QS", model=1),
    _WallKind("sign", 1.2, (1.4, 1.65), 0.3),
    _WallKind("extinguisher", 1.0, (0.8, 1.5), 0.5, model=0),
    _WallKind("bulletin", 0.8, (1.0, 1.9), 1.2),
    _WallKind("door", 1.0, (0.0, 2.1), 0.9),
    _WallKind("tv", 0.3, (1.0, 1.8), 1.4),
    _WallKind("fountain", 0.4, (0.6, 1.1), 0.5),
    _WallKind("cabinet", 1.5, (0.0, 1.3), 0.5, depth=0.45, perm="QS", row=(1, 4)),
    _WallKind("bookshelf", 0.8, (0.0, 1.8), 1.2, depth=0.35, perm="QS", row=(1, 3)),
    _WallKind("printer", 0.4, (0.0, 1.0), 0.6, depth=0.5, perm="QS"),
    _WallKind("bin", 0.6, (0.0, 0.8), 0.4, depth=0.4, perm="QS"),
    _WallKind("bike", 0.5, (0.0, 1.05), 1.7, depth=0.45, perm="QS"),
    _WallKind("box", 0.5, (0.0, 0.5), 0.5, depth=0.5, perm="QS", row=(1, 3)),
    _WallKind("fridge", 0.2, (0.0, 1.8), 0.7, depth=0.7, perm="QS"),
    _WallKind("workbench", 0.3, (0.0, 0.9), 2.4, depth=0.8, perm="QS"),
    _WallKind("robot", 0.3, (0.0, 0.6), 0.65, depth=0.45, perm="QS"),
)
"""What lab walls carry: weight, height span, width along the wall, depth of a standing unit, permanence,
how many identical units stand side by side, and a fixed model (the building's one extinguisher type)."""


def _wall_attributes(kind: _WallKind, rng: np.random.Generator) -> dict[str, Any]:
    """Attributes of one wall unit: the class's models, with a poster title, a room sign or a door state."""
    if kind.model is not None:
        attrs = draw_attributes(kind.cls, rng, {kind.cls: [MODELS[kind.cls][kind.model]]})
    else:
        attrs = draw_attributes(kind.cls, rng)
    if kind.cls == "banner":
        attrs["text"] = str(POSTER_TITLES[int(rng.integers(len(POSTER_TITLES)))])
    elif kind.cls == "sign":
        room = ROOM_TYPES[int(rng.integers(len(ROOM_TYPES)))]
        attrs["text"] = f"{int(rng.integers(100, 400))} {ROOM_NAMES[room]}"
    elif kind.cls == "door":
        attrs["state"] = str(("closed", "open", "half open")[int(rng.integers(3))])
    elif kind.cls == "tv":
        attrs["state"] = str(("showing slides", "screen off", "showing a video call")[int(rng.integers(3))])
    return attrs


def _place_wall_items(space: FreeSpace, b: LabBuilder, fp: FloorplanConfig) -> None:
    """Wall items and standing units on the reachable straight surfaces, spread ``wall_item_spacing_m``
    apart, in a random order of the surface points; rows of identical units where the wall allows."""
    rng = b.rng
    surface, normals = _boundary(space)
    if len(surface) == 0:
        return
    narrow = _flat(space, surface, normals, 0.25)
    surface, normals = surface[narrow], normals[narrow]
    kinds = list(WALL_KINDS)
    weights = np.array([k.weight for k in kinds])
    half_widths = np.array([0.5 * k.width for k in kinds])
    taken: list[NDArray[np.float64]] = []
    standing: list[tuple[NDArray[np.float64], float]] = []  # centre, radius of the placed footprints
    for i in rng.permutation(len(surface)).tolist():
        point, normal = surface[i], normals[i]
        if taken and float(np.min(np.hypot(*(np.asarray(taken) - point).T))) < fp.wall_item_spacing_m:
            continue
        taken.append(point)
        if rng.random() >= fp.wall_item_fraction:
            continue
        fits = _flat(space, np.tile(point, (len(kinds), 1)), np.tile(normal, (len(kinds), 1)), half_widths)
        if not fits.any():
            continue
        kind = kinds[int(rng.choice(len(kinds), p=fits * weights / (fits * weights).sum()))]
        tangent = np.array([-normal[1], normal[0]])
        n_units = int(rng.integers(kind.row[0], kind.row[1] + 1))
        gap = 0.05 if kind.depth > 0 else 0.6
        attrs = _wall_attributes(kind, rng)
        for unit in range(n_units):
            at = point + unit * (kind.width + gap) * tangent
            if not bool(_flat(space, at[None], normal[None], 0.5 * kind.width)[0]):
                break
            if unit:
                others = np.asarray(taken[:-unit]).reshape(-1, 2)
                if len(others) and float(np.min(np.hypot(*(others - at).T))) < fp.wall_item_spacing_m:
                    break
            facing = _angle(normal)
            if kind.depth > 0:
                centre = at + (0.5 * kind.depth + 0.03) * normal
                radius = 0.5 * math.hypot(kind.width, kind.depth)
                if any(float(np.hypot(*(c - centre))) < radius + r for c, r in standing):
                    break
                if not (
                    space.clearance_at(_rect_points(centre, facing + math.pi / 2, kind.width, kind.depth)) > 0
                ).all():
                    break
                standing.append((centre, radius))
                b.add(
                    kind.cls,
                    centre[0],
                    centre[1],
                    kind.perm,
                    kind.z,
                    kind.width,
                    normal=facing,
                    footprint=(kind.width, kind.depth, facing + math.pi / 2),
                    slack=0.5 * kind.depth + 0.1,
                    attrs=_copy(attrs),
                )
            else:
                b.add(
                    kind.cls, at[0], at[1], kind.perm, kind.z, kind.width, normal=facing, slack=0.1, attrs=_copy(attrs)
                )
            if unit:
                taken.append(at)


def _desk_island(
    b: LabBuilder, centre: NDArray[np.float64], yaw: float, n_desks: int, desk: dict[str, Any], cfg: LabWorldConfig
) -> None:
    """``n_desks`` pairs of back-to-back desks along ``yaw`` with a divider, monitors, towers, chairs and
    name cards: the open-plan cubicles of a real office, every island furnished with the same desk."""
    rng = b.rng
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    panel = draw_attributes("partition", rng)
    for k in range(n_desks):
        along = (k - 0.5 * (n_desks - 1)) * 1.4
        for side in (1.0, -1.0):
            out = side * v
            facing = _angle(out)
            base = centre + along * u
            desk_c = base + 0.35 * out
            b.add(
                "desk",
                desk_c[0],
                desk_c[1],
                "QS",
                (0.0, 0.75),
                1.3,
                normal=facing,
                footprint=(1.3, 0.7, yaw),
                slack=0.5,
                attrs=_copy(desk),
            )
            b.add("partition", base[0], base[1], "S", (0.75, 1.3), 1.3, normal=facing, slack=0.8, attrs=_copy(panel))
            offsets = (-0.3, 0.3) if rng.random() < cfg.second_monitor_probability else (float(rng.uniform(-0.2, 0.2)),)
            for off in offsets:
                m = base + 0.15 * out + off * u
                b.add("monitor", m[0], m[1], "QS", (0.95, 1.35), 0.55, normal=facing, slack=0.8)
            tower = desk_c + (0.45 if rng.random() < 0.5 else -0.45) * u
            b.add("computer", tower[0], tower[1], "QS", (0.0, 0.45), 0.25, slack=0.8)
            chair = base + (1.15 + float(rng.uniform(-0.1, 0.15))) * out + float(rng.uniform(-0.3, 0.3)) * u
            b.add("chair", chair[0], chair[1], "QS", (0.0, 1.1), 0.6)
            if rng.random() < cfg.nameplate_probability:
                attrs = draw_attributes("nameplate", rng)
                attrs["text"] = str(PERSON_NAMES[int(rng.integers(len(PERSON_NAMES)))])
                card = base + 0.7 * out - 0.5 * u
                b.add("nameplate", card[0], card[1], "S", (0.75, 0.87), 0.22, normal=facing, attrs=attrs)


def _meeting_table(b: LabBuilder, centre: NDArray[np.float64], yaw: float) -> None:
    """A meeting table with four to six identical chairs around it."""
    rng = b.rng
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    b.add("table", centre[0], centre[1], "QS", (0.0, 0.75), 2.4, footprint=(2.4, 1.0, yaw), slack=0.6, model=0)
    for k in range(int(rng.integers(4, 7))):
        side = 1.0 if k % 2 == 0 else -1.0
        chair = centre + (-0.9 + 0.6 * (k // 2)) * u + side * 0.8 * v
        b.add("chair", chair[0], chair[1], "QS", (0.0, 1.1), 0.6, model=0)


def _place_open_furniture(
    structure: OccupancyMap, b: LabBuilder, cfg: SimConfig, blocked: NDArray[np.bool_], yaw: float
) -> None:
    """Desk islands, meeting tables, robots and plants in open areas, with an aisle all round each clear
    of the structure and of ``blocked`` (the footprints so far, grown as pieces are placed)."""
    rng = b.rng
    fp = cfg.floorplan
    space = FreeSpace.of(structure, fp.edge_clearance_m, blocked)
    target = int(round(fp.furniture_per_100m2 * space.drive_area_m2 / 100.0))
    desk = draw_attributes("desk", rng)
    stride = max(1, int(round(0.5 / structure.resolution)))
    mask = np.zeros_like(space.reachable)
    mask[::stride, ::stride] = True
    rows, cols = np.nonzero(mask & space.reachable & (space.clearance >= 1.6))
    spots = structure.cell_to_world(np.stack([cols, rows], axis=-1))
    placed, misses = 0, 0
    n_desks, length, depth = _open_kind(rng)
    for i in rng.permutation(len(spots)).tolist():
        if placed >= target:
            break
        if misses >= 50:  # no room left for this one: something else
            n_desks, length, depth = _open_kind(rng)
            misses = 0
        centre = spots[i]
        turn = yaw + (0.5 * math.pi if rng.random() < 0.5 else 0.0)
        # an aisle of waypoint clearance plus a robot all round
        margin = 2.0 * fp.waypoint_clearance_m + 0.3
        points = _rect_points(centre, turn, length + 2 * margin, depth + 2 * margin)
        rows, cols, _ = space.cells(points)
        if (
            not (space.clearance_at(points) >= 0.05).all()
            or not space.reachable_at(points).all()
            or blocked[rows, cols].any()
        ):
            misses += 1
            continue
        first = len(b.objects)
        if n_desks > 0:
            _desk_island(b, centre, turn, n_desks, desk, cfg.lab)
        elif n_desks == 0:
            _meeting_table(b, centre, turn)
        elif rng.random() < 0.5:
            b.add("robot", centre[0], centre[1], "QS", (0.0, 0.6), 0.65, footprint=(0.65, 0.45, turn), slack=0.3)
        else:
            b.add("plant", centre[0], centre[1], "QS", (0.0, 1.2), 0.5)
        placed, misses = placed + 1, 0
        _block(blocked, structure, b.objects[first:], margin=0.6)
        n_desks, length, depth = _open_kind(rng)


def _open_kind(rng: np.random.Generator) -> tuple[int, float, float]:
    """What goes in the next open spot, (desks per island side or 0 for a meeting table or -1 for a robot
    or plant, length, depth): kept until a spot fits it, so small things do not crowd out the islands."""
    pick = float(rng.random())
    if pick < 0.6:
        n_desks = int(rng.integers(1, 4))
        return n_desks, 1.4 * n_desks, 2.9
    if pick < 0.85:
        return 0, 2.4, 2.6
    return -1, 0.7, 0.5


def _block(blocked: NDArray[np.bool_], occ: OccupancyMap, objects: list[WorldObject], margin: float = 0.0) -> None:
    """Mark the cells of ``objects`` in ``blocked``: footprints (grown by ``margin``), and a square around a
    floor object without one (a chair, a plant) that a route should still go round."""
    for obj in objects:
        if obj.footprint is not None:
            length, depth, yaw = obj.footprint
            area = (length + 2 * margin, depth + 2 * margin, yaw)
        elif obj.normal is None and obj.z[0] < 0.05:
            diameter = 2 * (FLOOR_OBJECT_RADIUS_M + margin)
            area = (diameter, diameter, 0.0)
        else:
            continue
        rows, cols = footprint_cells(occ.grid.shape, occ.resolution, occ.origin, replace(obj, footprint=area))
        blocked[rows, cols] = True


def _lab_objects(structure: OccupancyMap, cfg: SimConfig, rng: np.random.Generator) -> list[WorldObject]:
    b = LabBuilder(rng)
    space = FreeSpace.of(structure, cfg.floorplan.edge_clearance_m)
    _place_wall_items(space, b, cfg.floorplan)
    blocked = np.zeros(structure.grid.shape, dtype=bool)
    _block(blocked, structure, b.objects, margin=0.3)
    _, normals = _boundary(space)
    _place_open_furniture(structure, b, cfg, blocked, _building_yaw(normals))
    return b.objects


# --------------------------------------------------------------------------- grocery


@dataclass(frozen=True)
class _Rack:
    """An elongated obstacle: centre, unit long axis, half length and half width (metres)."""

    centre: NDArray[np.float64]
    axis: NDArray[np.float64]
    half_length: float
    half_width: float

    def bounds(self) -> tuple[float, float, float, float]:
        v = np.array([-self.axis[1], self.axis[0]])
        corners = np.array(
            [self.centre + a * self.half_length * self.axis + c * self.half_width * v for a in (-1, 1) for c in (-1, 1)]
        )
        return (
            float(corners[:, 0].min()),
            float(corners[:, 1].min()),
            float(corners[:, 0].max()),
            float(corners[:, 1].max()),
        )


def _blobs(blocking: NDArray[np.bool_], resolution: float, thin_m: float = 0.2) -> NDArray[np.int64]:
    """Labels of the blocking cells, thick parts apart from the thin structure joining them (a rack that
    touches a wall is its own blob): the cores deeper than ``thin_m``, grown back over their cells, then
    the thin rest labelled on its own."""
    depth = ndimage.distance_transform_edt(blocking)
    reach = thin_m / resolution
    cores, n_cores = ndimage.label(depth > reach, structure=np.ones((3, 3)))
    if n_cores:
        to_core, (rows, cols) = ndimage.distance_transform_edt(cores == 0, return_indices=True)
        grown = np.where(blocking & (to_core <= reach + 1.5), cores[rows, cols], 0)
    else:
        grown = np.zeros(blocking.shape, dtype=np.int32)
    rest, _ = ndimage.label(blocking & (grown == 0), structure=np.ones((3, 3)))
    return np.where(grown > 0, grown, np.where(rest > 0, rest + n_cores, 0)).astype(np.int64)


def _racks(space: FreeSpace, fp: FloorplanConfig) -> list[_Rack]:
    """Blocking blobs (occupied and unknown together, so an outlined rack counts whole) that are long,
    narrow but deeper than a wall, and nearly rectangular; the long axis is snapped to the grid when
    within 2 degrees of it."""
    occ = space.occ
    res = occ.resolution
    labels = _blobs(space.clearance <= 0.0, res)
    racks = []
    for index, window in enumerate(ndimage.find_objects(labels), start=1):
        if window is None:
            continue
        rows, cols = np.nonzero(labels[window] == index)
        if len(rows) < 8:
            continue
        xy = occ.cell_to_world(np.stack([cols + window[1].start, rows + window[0].start], axis=-1))
        centre = xy.mean(axis=0)
        _, vectors = np.linalg.eigh(np.cov((xy - centre).T))
        axis = vectors[:, 1]
        angle = math.atan2(float(axis[1]), float(axis[0]))
        snapped = round(angle / (0.5 * math.pi)) * 0.5 * math.pi
        if abs(angle - snapped) < math.radians(2.0):
            angle = snapped
        axis = np.array([math.cos(angle), math.sin(angle)])
        along = (xy - centre) @ axis
        across = (xy - centre) @ np.array([-axis[1], axis[0]])
        # the sides where most of the outline is (a real map's outline is a cell or two jagged)
        lo_a, hi_a = np.percentile(along, [1.0, 99.0])
        lo_c, hi_c = np.percentile(across, [1.0, 99.0])
        length, width = hi_a - lo_a + res, hi_c - lo_c + res
        fill = len(xy) * res * res / (length * width)
        if length < fp.rack_min_length_m or length < fp.rack_min_elongation * width or width < fp.rack_min_depth_m:
            continue
        if fill < 0.6:
            continue
        mid = centre + 0.5 * (lo_a + hi_a) * axis + 0.5 * (lo_c + hi_c) * np.array([-axis[1], axis[0]])
        racks.append(_Rack(mid, axis, 0.5 * length, 0.5 * width))
    return racks


def _open_runs(
    space: FreeSpace,
    start: NDArray[np.float64],
    direction: NDArray[np.float64],
    length: float,
    normal: NDArray[np.float64],
    min_run: float,
) -> list[tuple[float, float]]:
    """(s0, s1) stretches of the segment ``start + s * direction`` within two cells of structure with the
    robot's free space in front, at least ``min_run`` long."""
    res = space.occ.resolution
    s = np.arange(0.05, length, 0.1)
    if len(s) == 0:
        return []
    line = start[None, :] + s[:, None] * direction[None, :]
    ok = (
        (space.clearance_at(line) <= 2.0 * res)
        & (space.clearance_at(line + 0.3 * normal) >= 0.25)
        & space.reachable_at(line + 0.3 * normal)
    )
    runs, begin = [], None
    for k, good in enumerate(ok.tolist() + [False]):
        if good and begin is None:
            begin = k
        elif not good and begin is not None:
            s0, s1 = float(s[begin] - 0.05), float(s[k - 1] + 0.05)
            if s1 - s0 >= min_run:
                runs.append((s0, s1))
            begin = None
    return runs


def _shelf_faces(space: FreeSpace, racks: list[_Rack], endcaps: bool) -> tuple[list[ShelfFace], list[ShelfFace]]:
    """(long shelf faces, end caps) along the racks' sides where the robot can stand in front of them."""
    faces: list[ShelfFace] = []
    caps: list[ShelfFace] = []
    for rack in racks:
        u = rack.axis
        v = np.array([-u[1], u[0]])
        sides = [(u, v * side, rack.half_length, rack.half_width, "gondola") for side in (1.0, -1.0)]
        if endcaps:
            sides += [(v, u * side, rack.half_width, rack.half_length, "endcap") for side in (1.0, -1.0)]
        for direction, normal, half, offset, kind in sides:
            start = rack.centre + offset * normal - half * direction
            for s0, s1 in _open_runs(space, start, direction, 2 * half, normal, 1.0 if kind == "gondola" else 0.5):
                a, c = start + s0 * direction, start + s1 * direction
                face = ShelfFace(float(a[0]), float(a[1]), float(c[0]), float(c[1]), _angle(normal), kind)
                (faces if kind == "gondola" else caps).append(face)
    return faces, caps


def _grocery_objects(
    structure: OccupancyMap, cfg: SimConfig, rng: np.random.Generator
) -> tuple[list[WorldObject], dict[str, tuple[float, float, float, float]]]:
    fp = cfg.floorplan
    space = FreeSpace.of(structure, fp.edge_clearance_m)
    racks = _racks(space, fp)
    faces, caps = _shelf_faces(space, racks, cfg.grocery.endcaps)
    if not faces:
        raise ConfigError(
            f"no rack in the map: a grocery needs long narrow obstacles (>= {fp.rack_min_length_m:g} m long, "
            f"{fp.rack_min_elongation:g} times longer than wide, >= {fp.rack_min_depth_m:g} m deep) facing "
            "reachable free space",
            path=structure.source,
        )
    regions = {f"rack_{i}": rack.bounds() for i, rack in enumerate(racks)}
    return stock_shelves(faces, [], caps, cfg.grocery, rng), regions


# --------------------------------------------------------------------------- waypoints


def _spread(points: NDArray[np.float64], order: list[int], spacing: float) -> list[int]:
    """Indices of ``points`` taken greedily in ``order``, each at least ``spacing`` from those taken before."""
    chosen: list[int] = []
    kept = np.empty((0, 2))
    for i in order:
        if len(kept) and float(np.min(np.hypot(*(kept - points[i]).T))) < spacing:
            continue
        chosen.append(i)
        kept = np.vstack([kept, points[i]])
    return chosen


def _segments_clear(
    space: FreeSpace, a: NDArray[np.float64], b: NDArray[np.float64], clearance: float
) -> NDArray[np.bool_]:
    """For each pair of rows of ``a`` and ``b``: the straight segment keeps ``clearance`` all along."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    length = float(np.max(np.hypot(*(b - a).T)))
    t = np.linspace(0.0, 1.0, max(2, int(math.ceil(length / 0.05)) + 1))
    points = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    return np.asarray((space.clearance_at(points) >= clearance).all(axis=1), dtype=bool)


def _passage_lattice(space: FreeSpace, clearance: float) -> tuple[NDArray[np.int64], NDArray[np.float64], Any]:
    """(lattice index per cell, world points, sparse 8-neighbour graph) over every ``stride``-th cell
    (about 0.1 m apart) of the reachable space with ``clearance``; the index is -1 off the lattice."""
    res = space.occ.resolution
    stride = max(1, int(math.floor(0.1 / res + 1e-9)))
    passable = np.zeros(space.reachable.shape, dtype=bool)
    passable[::stride, ::stride] = True
    passable &= space.reachable & (space.clearance >= clearance)
    rows, cols = np.nonzero(passable)
    index = -np.ones(passable.shape, dtype=np.int64)
    index[rows, cols] = np.arange(len(rows))
    height, width = (int(v) for v in space.reachable.shape)
    src, dst, weights = [], [], []
    for dr, dc in ((0, stride), (stride, 0), (stride, stride), (stride, -stride)):
        c0, c1 = max(0, -dc), width - max(0, dc)
        a = index[: height - dr, c0:c1]
        b = index[dr:, c0 + dc : c1 + dc]
        both = (a >= 0) & (b >= 0)
        src.append(a[both])
        dst.append(b[both])
        weights.append(np.full(int(both.sum()), math.hypot(dr, dc) * res))
    u, v, w = np.concatenate(src), np.concatenate(dst), np.concatenate(weights)
    graph = coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([u, v]), np.concatenate([v, u]))), shape=(len(rows),) * 2
    )
    return index, space.occ.cell_to_world(np.stack([cols, rows], axis=-1)), graph.tocsr()


def _line_of_sight(
    space: FreeSpace, path: NDArray[np.float64], max_length: float, clearance: float
) -> list[NDArray[np.float64]]:
    """Points of ``path`` (first and last included) each joined to the next by a clear straight segment
    no longer than ``max_length``: the farthest visible point taken at every step."""
    out, i = [path[0]], 0
    while i < len(path) - 1:
        ahead = np.arange(i + 1, len(path))
        ahead = ahead[np.hypot(*(path[ahead] - path[i]).T) <= max_length]
        clear = _segments_clear(space, np.repeat(path[i][None], len(ahead), axis=0), path[ahead], clearance)
        i = int(ahead[clear][-1]) if clear.any() else int(ahead[0])
        out.append(path[i])
    return out


def _bridge(
    space: FreeSpace, nodes: NDArray[np.float64], edges: list[tuple[int, int]], fp: FloorplanConfig
) -> tuple[NDArray[np.float64], list[tuple[int, int]]]:
    """Join the graph's parts through narrow passages (doorways the waypoint spacing steps over): the
    shortest passable path from the largest part to the nearest other part, cut into clear segments
    with new waypoints, until one part remains or the rest cannot be reached."""
    index, lattice_xy, lattice = _passage_lattice(space, fp.edge_clearance_m + space.occ.resolution)
    if len(lattice_xy) == 0:
        return nodes, edges

    def lattice_id(point: NDArray[np.float64]) -> int:
        """The nearest lattice point to a waypoint (-1 when none is within a lattice step)."""
        rows, cols, inside = space.cells(point[None])
        window = index[max(0, rows[0] - 2) : rows[0] + 3, max(0, cols[0] - 2) : cols[0] + 3]
        near = window[window >= 0]
        if not inside[0] or len(near) == 0:
            return -1
        return int(near[np.argmin(np.hypot(*(lattice_xy[near] - point).T))])

    points, pairs = list(nodes), list(edges)
    ids = [lattice_id(p) for p in points]
    while True:
        n = len(points)
        graph = coo_matrix((np.ones(len(pairs)), ([a for a, _ in pairs], [b for _, b in pairs])), shape=(n, n))
        count, labels = connected_components(graph, directed=False)
        if count == 1:
            break
        main = int(np.argmax(np.bincount(labels)))
        from_lattice = {ids[k]: k for k in range(n) if labels[k] == main and ids[k] >= 0}
        if not from_lattice:
            break
        dist, pred, _ = dijkstra(lattice, indices=sorted(from_lattice), min_only=True, return_predecessors=True)
        others = [k for k in range(n) if labels[k] != main and ids[k] >= 0 and np.isfinite(dist[ids[k]])]
        if not others:
            break
        target = min(others, key=lambda k: (float(dist[ids[k]]), k))
        chain = [ids[target]]
        while pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        start = from_lattice[chain[-1]]
        path = lattice_xy[np.asarray(chain[::-1])]
        path[0], path[-1] = points[start], points[target]
        previous = start
        for stop in _line_of_sight(space, path, fp.edge_length_m, fp.edge_clearance_m)[1:-1]:
            points.append(stop)
            ids.append(lattice_id(stop))
            pairs.append((previous, len(points) - 1))
            previous = len(points) - 1
        pairs.append((previous, target))
    return np.asarray(points, dtype=np.float64).reshape(-1, 2), pairs


def waypoint_graph(
    space: FreeSpace, fp: FloorplanConfig, rng: np.random.Generator
) -> tuple[NDArray[np.float64], list[tuple[int, int]]]:
    """(nodes, edges) over the free space of ``space``: waypoints ``waypoint_spacing_m`` apart with
    ``waypoint_clearance_m`` (the widest places first, a little noise breaking ties), joined by clear
    segments up to ``edge_length_m``, thinned to a relative neighbourhood graph, largest part kept."""
    occ = space.occ
    stride = max(1, int(round(0.25 * fp.waypoint_spacing_m / occ.resolution)))
    lattice = np.zeros_like(space.reachable)
    lattice[::stride, ::stride] = True
    rows, cols = np.nonzero(lattice & space.reachable & (space.clearance >= fp.waypoint_clearance_m))
    if len(rows) < 2:
        raise ConfigError(
            f"the map's free space has no room for waypoints with {fp.waypoint_clearance_m:g} m clearance",
            path=occ.source,
        )
    points = occ.cell_to_world(np.stack([cols, rows], axis=-1))
    priority = space.clearance[rows, cols] + rng.uniform(0.0, 0.3, len(rows))
    nodes = points[_spread(points, np.argsort(-priority, kind="stable").tolist(), fp.waypoint_spacing_m)]
    distance = np.hypot(*(nodes[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1))
    ia, ib = np.nonzero(np.triu(distance <= fp.edge_length_m, k=1))
    clear = _segments_clear(space, nodes[ia], nodes[ib], fp.edge_clearance_m)
    ia, ib = ia[clear], ib[clear]
    linked = np.zeros(distance.shape, dtype=bool)
    linked[ia, ib] = linked[ib, ia] = True
    keep = []
    for a, b in zip(ia.tolist(), ib.tolist()):
        d = distance[a, b]
        witness = linked[a] & linked[b] & (distance[a] < d) & (distance[b] < d)
        keep.append(not witness.any())
    ia, ib = ia[np.asarray(keep, dtype=bool)], ib[np.asarray(keep, dtype=bool)]
    nodes, pairs = _bridge(space, nodes, list(zip(ia.tolist(), ib.tolist())), fp)
    ia = np.array([a for a, _ in pairs], dtype=np.int64)
    ib = np.array([b for _, b in pairs], dtype=np.int64)
    n = len(nodes)
    graph = coo_matrix((np.ones(len(ia)), (ia, ib)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels, minlength=1)
    main = int(np.argmax(sizes))
    if sizes[main] < 3:
        raise ConfigError(
            "the map's free space is too fragmented: no three waypoints are joined by clear straight segments",
            path=occ.source,
        )
    remap = -np.ones(n, dtype=np.int64)
    members = np.nonzero(labels == main)[0]
    remap[members] = np.arange(len(members))
    edges = [(int(remap[a]), int(remap[b])) for a, b in zip(ia.tolist(), ib.tolist()) if labels[a] == main]
    return nodes[members], edges


def _look_nodes(nodes: NDArray[np.float64], objects: list[WorldObject], fraction: float) -> list[int]:
    """The ``fraction`` of waypoints with the most objects within 3 m (none without any)."""
    if not objects or fraction <= 0.0:
        return []
    xy = np.array([o.xy for o in objects])
    near = (np.hypot(*(nodes[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) <= 3.0).sum(axis=1)
    order = np.argsort(-near, kind="stable")[: int(round(fraction * len(nodes)))]
    return sorted(int(i) for i in order if near[i] > 0)


# --------------------------------------------------------------------------- the world


def make_floorplan_world(structure: OccupancyMap, cfg: SimConfig, rng: np.random.Generator) -> World:
    """A ``cfg.domain`` world on ``structure`` (from :func:`load_floorplan`) with objects and waypoints
    drawn from ``rng``; :class:`ConfigError` naming the map when its free space is too small or split."""
    fp = cfg.floorplan
    space = FreeSpace.of(structure, fp.edge_clearance_m)
    if space.drive_area_m2 < fp.min_free_area_m2:
        raise ConfigError(
            f"the largest connected free space passable with {fp.edge_clearance_m:g} m clearance is "
            f"{space.drive_area_m2:.1f} m2 (< floorplan.min_free_area_m2 {fp.min_free_area_m2:g}): the map is too "
            "small or too fragmented for a simulated world",
            path=structure.source,
        )
    regions: dict[str, tuple[float, float, float, float]] = {}
    if cfg.domain == Domain.GROCERY:
        objects, regions = _grocery_objects(structure, cfg, rng)
    else:
        objects = _lab_objects(structure, cfg, rng)
    world = World(
        domain=str(cfg.domain),
        structure=structure.grid.copy(),
        resolution=structure.resolution,
        origin=structure.origin,
        objects=objects,
        nodes=np.zeros((0, 2)),
        edges=[],
        look_nodes=[],
        size_m=structure.size_m,
        regions=regions,
    )
    blocked = np.zeros(structure.grid.shape, dtype=bool)
    _block(blocked, structure, objects)
    nodes, edges = waypoint_graph(FreeSpace.of(world.occupancy(), fp.edge_clearance_m, blocked), fp, rng)
    world.nodes, world.edges = nodes, edges
    world.look_nodes = _look_nodes(nodes, objects, fp.look_fraction)
    return world
