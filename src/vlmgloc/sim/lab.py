"""The procedural lab floor: a corridor, rooms to the north, identical cubicle blocks to the south.

Layout (x to the right, y up)::

    +--------+--------+--------+--------+
    | room 0 | room 1 | room 2 | room 3 |   robot lab / office / meeting / lounge / storage
    +--door--+--door--+--door--+--door--+
    |             corridor               |   signs, extinguishers, bikes, banner, bins
    +--  --------  --------  --------  --+   openings onto the cubicle aisles
    |  [cubicle blocks] aisle [blocks]   |   back-to-back cubicles, identical geometry
    +------------------------------------+

Every cubicle has a desk, one or two monitors, a computer tower, a chair and a partition panel;
most are the same models, and only rarer variants and readable text (name cards, signs, notes)
tell them apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import ConfigError
from vlmgloc.sim.config import LabWorldConfig
from vlmgloc.sim.lab_vocab import (
    BANNER_TEXTS,
    MODELS,
    PERSON_NAMES,
    WHITEBOARD_NOTES,
    canonical_description,
    draw_attributes,
)
from vlmgloc.sim.world import GridCanvas, World, WorldObject

__all__ = ["make_lab_world", "LabBuilder", "ROOM_TYPES"]

WALL_M = 0.15
PARTITION_M = 0.1
POSTER_TITLES = (
    "ICRA 2025",
    "RSS WORKSHOP",
    "CORL 2024",
    "IROS 2024",
    "HUMANOIDS 2024",
    "GRAD SYMPOSIUM",
    "SEMINAR SERIES",
    "ROBOT LEARNING",
)
ROOM_TYPES = ("robot_lab", "office", "meeting", "lounge", "storage")
ROOM_NAMES = {
    "robot_lab": "ROBOTICS LAB",
    "office": "OFFICE",
    "meeting": "CONFERENCE",
    "lounge": "LOUNGE",
    "storage": "STORAGE",
}


class LabBuilder:
    """Accumulates objects with fresh ids; attributes drawn from :data:`MODELS`."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.objects: list[WorldObject] = []
        self.counts: dict[str, int] = {}

    def add(
        self,
        cls: str,
        x: float,
        y: float,
        perm: str,
        z: tuple[float, float],
        width: float,
        *,
        normal: float | None = None,
        footprint: tuple[float, float, float] | None = None,
        slack: float = 0.0,
        attrs: dict[str, Any] | None = None,
        model: int | None = None,
    ) -> WorldObject:
        if attrs is None:
            attrs = (
                draw_attributes(cls, self.rng)
                if model is None
                else {k: (list(v) if isinstance(v, list) else v) for k, v in MODELS[cls][model][1].items()}
            )
            attrs.setdefault("features", [])
        if cls == "monitor" and "state" not in attrs:
            attrs["state"] = _pick(
                self.rng,
                (
                    "screen off",
                    "showing code",
                    "showing a terminal",
                    "showing RViz",
                    "showing a spreadsheet",
                    "showing a desktop wallpaper",
                ),
            )
        if cls == "whiteboard" and "text" not in attrs and self.rng.random() < 0.7:
            attrs["text"] = _pick(self.rng, WHITEBOARD_NOTES)
            attrs["text_scale"] = 1.0
        number = self.counts.get(cls, 0)
        self.counts[cls] = number + 1
        obj = WorldObject(
            id=f"{cls}_{number:03d}",
            cls=cls,
            x=float(x),
            y=float(y),
            perm=perm,
            z=z,
            width_m=float(width),
            normal=normal,
            attributes=attrs,
            footprint=footprint,
            slack_m=slack,
            description=canonical_description(attrs),
        )
        self.objects.append(obj)
        return obj


def _copy(attrs: dict[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, list) else v) for k, v in attrs.items()}


def _pick(rng: np.random.Generator, items: tuple[str, ...] | list[str]) -> str:
    return str(items[int(rng.integers(len(items)))])


def _cubicle(
    b: LabBuilder, x_open: float, x_back: float, y0: float, y1: float, cfg: LabWorldConfig, panel: dict[str, Any]
) -> None:
    """Desk against the back partition, monitors, tower, chair, partition panel, name card."""
    rng = b.rng
    facing = math.pi if x_open < x_back else 0.0  # direction from the desk towards the opening
    sign = -1.0 if x_open < x_back else 1.0  # +x when the opening is east
    back = x_back + sign * 0.5 * PARTITION_M
    yc = 0.5 * (y0 + y1)
    desk_x = back + sign * 0.375
    b.add(
        "desk",
        desk_x,
        yc,
        "QS",
        (0.0, 0.75),
        y1 - y0 - 0.2,
        normal=facing,
        footprint=(y1 - y0 - 0.2, 0.7, math.pi / 2),
        slack=0.5,
    )
    b.add("partition", back, yc, "S", (0.75, 1.5), y1 - y0 - 0.1, normal=facing, slack=0.8, attrs=_copy(panel))
    offsets = (-0.3, 0.3) if rng.random() < cfg.second_monitor_probability else (float(rng.uniform(-0.2, 0.2)),)
    for off in offsets:
        b.add("monitor", back + sign * 0.2, yc + off, "QS", (0.95, 1.35), 0.55, normal=facing, slack=0.8)
    tower_y = y0 + 0.3 if rng.random() < 0.5 else y1 - 0.3
    b.add("computer", desk_x, tower_y, "QS", (0.0, 0.45), 0.25, slack=0.8)
    chair_x = back + sign * (0.7 + 0.45 + float(rng.uniform(-0.1, 0.15)))
    b.add("chair", chair_x, yc + float(rng.uniform(-0.35, 0.35)), "QS", (0.0, 1.1), 0.6)
    if rng.random() < 0.5:
        b.add(
            "bin",
            desk_x - sign * 0.2,
            y1 - 0.35 if tower_y < yc else y0 + 0.35,
            "QS",
            (0.0, 0.4),
            0.3,
            model=0,
            slack=0.8,
        )
    if rng.random() < 0.2:
        b.add("plant", back + sign * 0.15, yc + float(rng.choice([-0.6, 0.6])), "QS", (0.75, 1.2), 0.25, slack=0.8)
    if rng.random() < cfg.nameplate_probability:
        attrs = draw_attributes("nameplate", rng)
        attrs["text"] = _pick(rng, PERSON_NAMES)
        b.add("nameplate", x_open, y0 + 0.12, "S", (1.2, 1.32), 0.22, normal=facing, attrs=attrs)


def _wall_item(
    b: LabBuilder,
    cls: str,
    x: float,
    y: float,
    normal: float,
    z: tuple[float, float],
    width: float,
    perm: str = "S",
    **kwargs: Any,
) -> WorldObject:
    return b.add(cls, x, y, perm, z, width, normal=normal, **kwargs)


def _standing(
    b: LabBuilder,
    cls: str,
    x: float,
    y: float,
    yaw: float,
    length: float,
    depth: float,
    z: tuple[float, float],
    perm: str = "QS",
    normal: float | None = None,
    **kwargs: Any,
) -> WorldObject:
    """A free-standing object whose footprint a planar lidar sees."""
    return b.add(
        cls, x, y, perm, z, length, normal=normal, footprint=(length, depth, yaw), slack=0.5 * depth + 0.1, **kwargs
    )


def _room(b: LabBuilder, kind: str, x0: float, y0: float, x1: float, y1: float, door_x: float) -> None:
    """Furniture along the walls of a room (x0..x1, y0..y1 inside the walls), centre kept free."""
    rng = b.rng
    wcx = 0.5 * (x0 + x1)
    north = y1
    if kind == "robot_lab":
        _standing(b, "workbench", wcx, north - 0.4, 0.0, 2.4, 0.8, (0.0, 0.9), normal=-math.pi / 2)
        b.add("robot", wcx + 0.4, north - 0.45, "QS", (0.9, 1.6), 0.6, model=2, slack=0.9)
        _standing(b, "cabinet", x1 - 0.3, north - 1.5, math.pi / 2, 1.1, 0.5, (0.0, 1.7), normal=math.pi, model=2)
        _standing(b, "cabinet", x1 - 0.3, y0 + 1.0, math.pi / 2, 0.7, 0.5, (0.0, 1.0), normal=math.pi, model=3)
        for k in range(int(rng.integers(1, 4))):
            _standing(b, "robot", x0 + 1.0 + 1.3 * k, y0 + 0.9, 0.0, 0.65, 0.45, (0.0, 0.6))
        _wall_item(b, "whiteboard", x0, 0.5 * (y0 + y1), 0.0, (0.9, 2.0), 1.8)
        _standing(b, "table", x0 + 0.45, north - 0.7, math.pi / 2, 1.2, 0.7, (0.0, 0.75), normal=0.0)
        b.add("printer", x0 + 0.45, north - 0.7, "QS", (0.75, 1.2), 0.45, model=1, slack=0.5)
        for _ in range(int(rng.integers(1, 4))):
            _standing(b, "box", x1 - 0.35, y0 + float(rng.uniform(1.8, 2.4)), 0.0, 0.45, 0.45, (0.0, 0.45))
    elif kind == "office":
        n_desks = int(rng.integers(2, 4))
        for k in range(n_desks):
            dx = x0 + 0.9 + k * (x1 - x0 - 1.8) / max(1, n_desks - 1)
            _standing(b, "desk", dx, north - 0.4, 0.0, 1.4, 0.7, (0.0, 0.75), normal=-math.pi / 2)
            b.add("monitor", dx, north - 0.25, "QS", (0.95, 1.35), 0.55, normal=-math.pi / 2, slack=0.8)
            b.add("computer", dx + 0.5, north - 0.4, "QS", (0.0, 0.45), 0.25, slack=0.5)
            b.add("chair", dx + float(rng.uniform(-0.2, 0.2)), north - 1.25, "QS", (0.0, 1.1), 0.6)
        _standing(b, "bookshelf", x0 + 0.2, y0 + 1.3, math.pi / 2, 1.2, 0.35, (0.0, 1.8), normal=0.0)
        _wall_item(b, "whiteboard", x1, 0.5 * (y0 + y1), math.pi, (0.9, 2.0), 1.6)
        if rng.random() < 0.6:
            b.add("plant", x1 - 0.3, y0 + 0.35, "QS", (0.0, 1.0), 0.4)
    elif kind == "meeting":
        table_y = north - 1.35
        _standing(b, "table", wcx, table_y, 0.0, 2.4, 1.0, (0.0, 0.75), model=0)
        for k in range(int(rng.integers(4, 7))):
            side = 1.0 if k % 2 == 0 else -1.0
            b.add("chair", wcx - 0.9 + 0.6 * (k // 2), table_y + side * 0.8, "QS", (0.0, 1.1), 0.6, model=0)
        _wall_item(
            b,
            "tv",
            x0,
            table_y,
            0.0,
            (1.0, 1.8),
            1.4,
            attrs={
                "noun": "wall-mounted TV",
                "colour": "black",
                "material": "",
                "features": [],
                "state": _pick(rng, ("showing slides", "screen off", "showing a video call")),
            },
        )
        _wall_item(b, "whiteboard", x1, table_y, math.pi, (0.9, 2.0), 1.8)
    elif kind == "lounge":
        _standing(b, "fridge", x0 + 0.4, north - 0.4, 0.0, 0.7, 0.7, (0.0, 1.8), normal=-math.pi / 2)
        _standing(b, "couch", x1 - 1.3, north - 0.45, 0.0, 2.0, 0.85, (0.0, 0.9), normal=-math.pi / 2)
        _standing(b, "table", wcx - 0.6, north - 0.6, 0.0, 1.0, 0.6, (0.0, 0.75), model=1)
        _standing(b, "bin", x0 + 0.3, y0 + 0.9, 0.0, 0.4, 0.4, (0.0, 0.8), model=0)
        _standing(b, "bin", x0 + 0.3, y0 + 1.4, 0.0, 0.4, 0.4, (0.0, 0.8), model=1)
        _wall_item(b, "bulletin", x1, 0.5 * (y0 + y1) - 0.5, math.pi, (1.0, 1.9), 1.2)
    else:  # storage
        for k in range(int(rng.integers(2, 4))):
            _standing(
                b,
                "bookshelf",
                x0 + 0.8 + 1.3 * k,
                north - 0.25,
                0.0,
                1.2,
                0.45,
                (0.0, 1.9),
                normal=-math.pi / 2,
                model=1,
            )
        for _ in range(int(rng.integers(3, 6))):
            _standing(
                b,
                "box",
                float(rng.uniform(x1 - 1.2, x1 - 0.4)),
                float(rng.uniform(y0 + 0.4, y0 + 2.4)),
                0.0,
                0.5,
                0.5,
                (0.0, 0.5),
            )
        _standing(b, "cabinet", x0 + 0.3, y0 + 1.0, math.pi / 2, 0.9, 0.5, (0.0, 1.8), normal=0.0, model=1)
        _standing(b, "box", x0 + 0.35, y0 + 2.3, 0.0, 0.6, 0.6, (0.0, 0.7), model=1)
    if door_x < x0 + 0.5 or door_x > x1 - 0.5:
        raise ConfigError("room door outside its room (internal layout error)")


def _segment_clear(
    occ_distance: Callable[[NDArray[np.float64]], NDArray[np.float64]], a: np.ndarray, b: np.ndarray, clearance: float
) -> bool:
    n = max(2, int(np.linalg.norm(b - a) / 0.05) + 1)
    pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
    return bool(np.all(occ_distance(pts) >= clearance))


@dataclass(frozen=True)
class _LabLayout:
    """Where the parts of the floor go (metres): checked against ``cfg`` before anything is drawn."""

    width: float
    height: float
    wall: float
    corridor_y0: float
    corridor_y1: float
    cubicle_x: float
    cubicle_y: float
    n_blocks: int
    per_column: int
    block_w: float
    aisle: float
    south_aisle: float
    block_y0: float
    block_y1: float
    aisle_x: list[float]
    n_rooms: int
    room_w: float
    room_y0: float
    room_y1: float

    @property
    def corridor_mid(self) -> float:
        return 0.5 * (self.corridor_y0 + self.corridor_y1)

    def block_x0(self, i: int) -> float:
        """West edge of cubicle block ``i``."""
        return self.wall + self.aisle + i * (self.block_w + self.aisle)

    def room_x0(self, r: int) -> float:
        """West edge of room ``r`` (outer walls and half the partition walls included)."""
        return self.wall + r * self.room_w


def _lab_layout(cfg: LabWorldConfig) -> _LabLayout:
    """The floor plan's measures; :class:`ConfigError` when the rooms, blocks or aisles do not fit."""
    W, H, t = cfg.width_m, cfg.height_m, WALL_M
    cy0, cy1 = cfg.corridor_y_m, cfg.corridor_y_m + cfg.corridor_width_m
    if cy1 + t + 3.0 > H - t:
        raise ConfigError(f"rooms need >= 3 m north of the corridor: height_m {H} is too small for corridor_y_m {cy0}")
    cub_x, cub_y = cfg.cubicle_size_m
    nb, k = cfg.n_cubicle_blocks, cfg.cubicles_per_column
    block_w = 2 * cub_x
    aisle = (W - 2 * t - nb * block_w) / (nb + 1)
    if aisle < 1.2:
        raise ConfigError(f"{nb} cubicle blocks of {block_w:.1f} m leave aisles of {aisle:.2f} m (< 1.2 m) in {W} m")
    open_h = cy0 - 2 * t
    col_h = k * cub_y
    if open_h - col_h < 2.2:
        raise ConfigError(f"{k} cubicles of {cub_y} m do not fit south of the corridor (corridor_y_m {cy0})")
    south_aisle = 0.55 * (open_h - col_h)
    by0 = t + south_aisle
    return _LabLayout(
        width=W,
        height=H,
        wall=t,
        corridor_y0=cy0,
        corridor_y1=cy1,
        cubicle_x=cub_x,
        cubicle_y=cub_y,
        n_blocks=nb,
        per_column=k,
        block_w=block_w,
        aisle=aisle,
        south_aisle=south_aisle,
        block_y0=by0,
        block_y1=by0 + col_h,
        aisle_x=[t + 0.5 * aisle + i * (block_w + aisle) for i in range(nb + 1)],
        n_rooms=cfg.n_rooms,
        room_w=(W - 2 * t) / cfg.n_rooms,
        room_y0=cy1 + t,
        room_y1=H - t,
    )


def _walls(lay: _LabLayout) -> GridCanvas:
    """The outer walls and the corridor's; the south corridor wall has an opening onto every cubicle aisle."""
    W, H, t = lay.width, lay.height, lay.wall
    canvas = GridCanvas(W, H)
    canvas.free(0.0, 0.0, W, H)
    for rect in ((0, 0, W, t), (0, H - t, W, H), (0, 0, t, H), (W - t, 0, W, H)):
        canvas.wall(*rect)
    canvas.wall(0, lay.corridor_y0 - t, W, lay.corridor_y0)
    for ax in lay.aisle_x:
        canvas.free(ax - 0.8, lay.corridor_y0 - t, ax + 0.8, lay.corridor_y0)
    canvas.wall(0, lay.corridor_y1, W, lay.corridor_y1 + t)
    return canvas


def _rooms(
    canvas: GridCanvas, b: LabBuilder, lay: _LabLayout, rng: np.random.Generator
) -> tuple[list[str], list[float]]:
    """The rooms north of the corridor, each with a door, a room sign and its furniture; (kinds, door x)."""
    t, cy1, ry0, ry1 = lay.wall, lay.corridor_y1, lay.room_y0, lay.room_y1
    n_rooms = lay.n_rooms
    kinds = ["robot_lab"] + [ROOM_TYPES[int(i)] for i in rng.integers(1, len(ROOM_TYPES), size=n_rooms - 1)]
    kinds = [kinds[int(i)] for i in rng.permutation(len(kinds))]
    door_xs: list[float] = []
    for r in range(n_rooms):
        rx0 = lay.room_x0(r)
        rx1 = rx0 + lay.room_w
        if r < n_rooms - 1:
            canvas.wall(rx1 - 0.5 * t, ry0, rx1 + 0.5 * t, ry1)
        inner0, inner1 = rx0 + (0.5 * t if r else 0.0), rx1 - (0.5 * t if r < n_rooms - 1 else 0.0)
        door_x = float(rng.uniform(inner0 + 0.9, inner1 - 1.9)) + 0.5
        door_xs.append(door_x)
        canvas.free(door_x - 0.5, cy1, door_x + 0.5, cy1 + t)
        b.add(
            "door",
            door_x,
            cy1 + 0.5 * t,
            "S",
            (0.0, 2.1),
            0.9,
            slack=0.2,
            attrs={**draw_attributes("door", rng), "state": _pick(rng, ("open", "propped open", "half open"))},
        )
        sign_attrs = draw_attributes("sign", rng)
        sign_attrs["text"] = f"{2102 + 2 * r} {ROOM_NAMES[kinds[r]]}"
        sign_x = door_x - 0.8 if door_x - 0.8 > inner0 + 0.2 else door_x + 0.8
        b.add("sign", sign_x, cy1, "S", (1.4, 1.65), 0.3, normal=-math.pi / 2, attrs=sign_attrs)
        _room(b, kinds[r], inner0, ry0, inner1, ry1, door_x)
    return kinds, door_xs


def _cubicle_blocks(
    canvas: GridCanvas, b: LabBuilder, lay: _LabLayout, cfg: LabWorldConfig, rng: np.random.Generator
) -> None:
    """The open plan's blocks of back-to-back cubicles, one partition fabric per block."""
    by0, by1, cub_x, cub_y, k = lay.block_y0, lay.block_y1, lay.cubicle_x, lay.cubicle_y, lay.per_column
    for i in range(lay.n_blocks):
        bx0 = lay.block_x0(i)
        mid = bx0 + cub_x
        panel = draw_attributes("partition", rng)  # one fabric per block, as offices are furnished
        canvas.wall(mid - 0.5 * PARTITION_M, by0, mid + 0.5 * PARTITION_M, by1)
        for j in range(k + 1):
            yj = by0 + j * cub_y
            canvas.wall(bx0, yj - 0.5 * PARTITION_M, bx0 + lay.block_w, yj + 0.5 * PARTITION_M)
            # the side panels as seen from the aisles (a VLM reports them as cubicle walls)
            for x_end, inward in ((bx0, 1.0), (bx0 + lay.block_w, -1.0)):
                b.add("partition", x_end + inward * 0.5, yj, "S", (0.0, 1.5), 1.0, slack=0.6, attrs=_copy(panel))
        for j in range(k):
            y0 = by0 + j * cub_y + 0.5 * PARTITION_M
            y1 = by0 + (j + 1) * cub_y - 0.5 * PARTITION_M
            _cubicle(b, bx0, mid, y0, y1, cfg, panel)
            _cubicle(b, bx0 + lay.block_w, mid, y0, y1, cfg, panel)


def _corridor_furnishings(
    b: LabBuilder, lay: _LabLayout, door_xs: list[float], rng: np.random.Generator
) -> list[float]:
    """Exit signs, extinguishers, bikes, a banner, a bulletin board, a fountain and a bin along the corridor;
    returns the north-wall spots left in their drawn order (the corridor posters take the later ones)."""
    W, t, cy0, cy1, cmid = lay.width, lay.wall, lay.corridor_y0, lay.corridor_y1, lay.corridor_mid
    exit_sign = {
        "noun": "exit sign",
        "colour": "red",
        "material": "",
        "features": [],
        "text": "EXIT",
        "text_scale": 1.5,
    }
    b.add("sign", t, cmid, "S", (1.9, 2.2), 0.4, normal=0.0, attrs=_copy(exit_sign))
    b.add("sign", W - t, cmid, "S", (1.9, 2.2), 0.4, normal=math.pi, attrs=_copy(exit_sign))
    wall_spots = [x for x in np.linspace(t + 1.2, W - t - 1.2, 14) if all(abs(x - d) > 1.1 for d in door_xs)]
    south_spots = [x for x in np.linspace(t + 1.2, W - t - 1.2, 14) if all(abs(x - a) > 1.3 for a in lay.aisle_x)]
    order = [wall_spots[int(i)] for i in rng.permutation(len(wall_spots))]
    south = [south_spots[int(i)] for i in rng.permutation(len(south_spots))]
    for x in order[:2]:
        _wall_item(b, "extinguisher", x, cy1, -math.pi / 2, (0.8, 1.5), 0.5)
    for x in order[2 : 2 + int(rng.integers(1, 4))]:
        _standing(b, "bike", x, cy1 - 0.27, 0.0, 1.7, 0.45, (0.0, 1.05), normal=-math.pi / 2)
    if len(south) >= 3:
        banner = draw_attributes("banner", rng, {"banner": [MODELS["banner"][0]]})
        banner["text"] = _pick(rng, BANNER_TEXTS)
        _wall_item(b, "banner", south[0], cy0, math.pi / 2, (1.2, 2.2), 1.6, perm="QS", attrs=banner)
        _wall_item(b, "bulletin", south[1], cy0, math.pi / 2, (1.0, 1.9), 1.2)
        _wall_item(b, "fountain", south[2], cy0, math.pi / 2, (0.6, 1.1), 0.5)
        poster = draw_attributes("banner", rng, {"banner": [MODELS["banner"][1]]})
        poster["text"] = _pick(rng, POSTER_TITLES)
        if len(south) >= 4:
            _wall_item(b, "banner", south[3], cy0, math.pi / 2, (1.0, 2.0), 0.9, perm="QS", attrs=poster)
    for x in order[5:6]:
        _standing(b, "bin", x, cy1 - 0.22, 0.0, 0.4, 0.4, (0.0, 0.8), model=1)
    return order


def _open_plan_perimeter(b: LabBuilder, lay: _LabLayout, rng: np.random.Generator) -> None:
    """Cabinets along the west wall, a printer by the east wall, whiteboards and windows on the south wall."""
    W, t, by0 = lay.width, lay.wall, lay.block_y0
    for j in range(int(rng.integers(2, 4))):
        _standing(b, "cabinet", t + 0.25, by0 + 0.6 + 0.55 * j, math.pi / 2, 0.5, 0.45, (0.0, 1.3), normal=0.0, model=0)
    _standing(b, "printer", W - t - 0.35, by0 + 0.6, math.pi / 2, 0.6, 0.5, (0.0, 1.0), normal=math.pi, model=0)
    boards = [float(x) for x in rng.choice(np.linspace(t + 2.0, W - t - 2.0, 6), size=2, replace=False)]
    for x in boards:
        _wall_item(b, "whiteboard", x, t, math.pi / 2, (0.9, 2.0), 1.8)
    for x in np.arange(t + 1.5, W - t - 1.0, 3.0):
        if all(abs(float(x) - bx) > 1.3 for bx in boards):
            _wall_item(b, "window", float(x), t, math.pi / 2, (0.9, 2.2), 1.4)


def _corridor_posters(b: LabBuilder, lay: _LabLayout, order: list[float], rng: np.random.Generator) -> None:
    """Two to four conference posters on the corridor's north wall, at spots no other item took."""
    for x in order[6 : 6 + int(rng.integers(2, 5))]:
        poster = draw_attributes("banner", rng, {"banner": [MODELS["banner"][1]]})
        poster["text"] = _pick(rng, POSTER_TITLES)
        _wall_item(b, "banner", x, lay.corridor_y1, -math.pi / 2, (1.0, 2.0), 0.9, perm="QS", attrs=poster)


def _waypoint_graph(
    lay: _LabLayout, door_xs: list[float]
) -> tuple[list[tuple[float, float]], list[tuple[int, int]], list[int]]:
    """(nodes, edges, look nodes): a line of waypoints up every aisle, joined along the south wall and the
    corridor, and into every room through its door; the robot looks around at the cubicles and rooms."""
    t, cmid, by0, by1, cub_y = lay.wall, lay.corridor_mid, lay.block_y0, lay.block_y1, lay.cubicle_y
    ry0, ry1 = lay.room_y0, lay.room_y1
    nodes: list[tuple[float, float]] = []
    edges: list[tuple[int, int]] = []
    look: list[int] = []
    bottoms, tops, corridor_nodes = [], [], []
    for ax in lay.aisle_x:
        ids = []
        ids.append(len(nodes))
        nodes.append((ax, t + 0.5 * lay.south_aisle))
        for j in range(lay.per_column):
            ids.append(len(nodes))
            nodes.append((ax, by0 + (j + 0.5) * cub_y))
            look.append(ids[-1])
        ids.append(len(nodes))
        nodes.append((ax, 0.5 * (by1 + lay.corridor_y0 - t)))
        ids.append(len(nodes))
        nodes.append((ax, cmid))
        edges.extend(zip(ids[:-1], ids[1:]))
        bottoms.append(ids[0])
        tops.append(ids[-2])
        corridor_nodes.append((ax, ids[-1]))
    edges.extend(zip(bottoms[:-1], bottoms[1:]))
    edges.extend(zip(tops[:-1], tops[1:]))
    for r, dx in enumerate(door_xs):
        cid = len(nodes)
        nodes.append((dx, cmid))
        entry = len(nodes)
        nodes.append((dx, ry0 + 0.9))
        inside = len(nodes)
        nodes.append((lay.room_x0(r) + 0.5 * lay.room_w, ry0 + 0.45 * (ry1 - ry0)))
        corridor_nodes.append((dx, cid))
        edges.extend([(cid, entry), (entry, inside)])
        look.extend([entry, inside])
    for x in (t + 0.9, lay.width - t - 0.9):
        corridor_nodes.append((x, len(nodes)))
        nodes.append((x, cmid))
    corridor_nodes.sort()
    edges.extend((a, c) for (_, a), (_, c) in zip(corridor_nodes[:-1], corridor_nodes[1:]))
    return nodes, edges, look


def _regions(lay: _LabLayout, kinds: list[str]) -> dict[str, tuple[float, float, float, float]]:
    """Named rectangles (x0, y0, x1, y1): the corridor, each room by its kind, each cubicle block."""
    return {
        "corridor": (0.0, lay.corridor_y0, lay.width, lay.corridor_y1),
        **{
            f"room_{r}_{kinds[r]}": (lay.room_x0(r), lay.room_y0, lay.room_x0(r + 1), lay.room_y1)
            for r in range(lay.n_rooms)
        },
        **{
            f"block_{i}": (lay.block_x0(i), lay.block_y0, lay.block_x0(i) + lay.block_w, lay.block_y1)
            for i in range(lay.n_blocks)
        },
    }


def make_lab_world(cfg: LabWorldConfig, rng: np.random.Generator) -> World:
    """Build a lab floor from ``cfg`` with furniture and attributes drawn from ``rng``.

    The steps run in a fixed order (walls, rooms, cubicle blocks, corridor, open-plan perimeter, corridor
    posters), so the same seed draws the same numbers for the same parts. Waypoint edges that pass closer
    than 0.3 m to an obstacle are dropped, and with them the waypoints no edge reaches.
    """
    lay = _lab_layout(cfg)
    canvas = _walls(lay)
    b = LabBuilder(rng)
    kinds, door_xs = _rooms(canvas, b, lay, rng)
    _cubicle_blocks(canvas, b, lay, cfg, rng)
    order = _corridor_furnishings(b, lay, door_xs, rng)
    _open_plan_perimeter(b, lay, rng)
    _corridor_posters(b, lay, order, rng)
    nodes, edges, look = _waypoint_graph(lay, door_xs)
    world = World(
        domain="lab",
        structure=canvas.grid,
        resolution=canvas.resolution,
        origin=canvas.origin,
        objects=b.objects,
        nodes=np.asarray(nodes, dtype=np.float64),
        edges=edges,
        look_nodes=look,
        size_m=(lay.width, lay.height),
        regions=_regions(lay, kinds),
    )
    occ = world.occupancy()
    keep = [e for e in world.edges if _segment_clear(occ.distance_at, world.nodes[e[0]], world.nodes[e[1]], 0.3)]
    return _compact(world, keep)


def _compact(world: World, edges: list[tuple[int, int]]) -> World:
    """Keep only waypoints on ``edges`` (a room's inside point drops out when furniture blocks it)."""
    used = sorted({n for e in edges for n in e})
    remap = {old: new for new, old in enumerate(used)}
    neighbours: dict[int, set[int]] = {n: set() for n in used}
    for a, c in edges:
        neighbours[a].add(c)
        neighbours[c].add(a)
    seen, stack = {used[0]}, [used[0]]
    while stack:
        for m in neighbours[stack.pop()]:
            if m not in seen:
                seen.add(m)
                stack.append(m)
    if len(seen) != len(used):
        raise ConfigError("lab layout splits the free space into parts no route joins (try other world parameters)")
    world.nodes = world.nodes[used]
    world.edges = [(remap[a], remap[c]) for a, c in edges]
    world.look_nodes = [remap[n] for n in world.look_nodes if n in remap]
    return world
