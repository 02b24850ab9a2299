"""Transient things, drawn afresh for every sequence: people walking, parked carts, clutter.

People follow their own random routes over the waypoint graph; they block scans and sight lines
(discs) and, in the lab, the VLM reports them (tagged D, sometimes wrongly QS). Parked carts are
discs beside a path; in the grocery they hold a few products the detector crops like any other
(a product seen where it is not stocked). Lab clutter: jackets over chairs, backpacks on the floor,
mugs on desks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain
from vlmgloc.sim.config import MotionProfile, SimConfig
from vlmgloc.sim.lab_vocab import DYNAMIC_MODELS, canonical_description, draw_attributes
from vlmgloc.sim.trajectory import random_route, route_keyframes
from vlmgloc.sim.world import World, WorldObject

__all__ = ["Dynamics", "draw_dynamics"]


@dataclass
class Dynamics:
    """One sequence's transient objects.

    Attributes:
        people: one WorldObject per person (its x, y are replaced per frame by ``tracks``).
        tracks: keyframes ``(K, 4)`` per person (t, x, y, theta), times relative to the sequence start.
        discs: (C, 2) fixed occluding discs (parked carts).
        objects: visible transient objects at fixed places (carts, their contents, clutter).
    """

    people: list[WorldObject] = field(default_factory=list)
    tracks: list[NDArray[np.float64]] = field(default_factory=list)
    discs: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    objects: list[WorldObject] = field(default_factory=list)

    def occluders(self, times: NDArray[np.float64]) -> NDArray[np.float64]:
        """(F, P + C, 2) occluding disc centres at ``times`` (people then parked carts)."""
        return np.concatenate(
            [self.people_positions(times), np.broadcast_to(self.discs[None], (len(times), len(self.discs), 2))], axis=1
        )

    def people_positions(self, times: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.zeros((len(times), len(self.tracks), 2))
        for p, kf in enumerate(self.tracks):
            out[:, p, 0] = np.interp(times, kf[:, 0], kf[:, 1])
            out[:, p, 1] = np.interp(times, kf[:, 0], kf[:, 2])
        return out


def _dyn(
    cls: str,
    index: int,
    x: float,
    y: float,
    z: tuple[float, float],
    width: float,
    rng: np.random.Generator,
    slack: float = 0.0,
) -> WorldObject:
    attrs = draw_attributes(cls, rng, DYNAMIC_MODELS)
    return WorldObject(
        id=f"dyn_{cls}_{index:02d}",
        cls=cls,
        x=x,
        y=y,
        perm="D",
        z=z,
        width_m=width,
        attributes=attrs,
        slack_m=slack,
        description=canonical_description(attrs),
    )


def _beside_path(
    world: World,
    rng: np.random.Generator,
    distance_at: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    offset: float,
    clearance: float,
) -> tuple[float, float] | None:
    for _ in range(20):
        a, b = world.edges[int(rng.integers(len(world.edges)))]
        p, q = world.nodes[a], world.nodes[b]
        u = float(rng.uniform(0.2, 0.8))
        d = q - p
        length = float(np.hypot(*d))
        if length < 1e-6:
            continue
        normal = np.array([-d[1], d[0]]) / length
        point = p + u * d + (offset if rng.random() < 0.5 else -offset) * normal
        if float(distance_at(point[None])[0]) >= clearance:
            return float(point[0]), float(point[1])
    return None


def draw_dynamics(world: World, cfg: SimConfig, duration_s: float, rng: np.random.Generator) -> Dynamics:
    """People, carts and clutter for one sequence lasting ``duration_s`` (times from its start)."""
    dyn = Dynamics()
    dcfg = cfg.dynamics
    occ = world.occupancy()
    walker = MotionProfile(
        speed_mps=dcfg.person_speed_mps,
        turn_rate_rps=1.5,
        stop_probability=0.3,
        stop_duration_s=(2.0, 8.0),
        look_around_probability=0.0,
        lateral_jitter_m=0.0,
    )
    n_people = int(rng.integers(dcfg.people[0], dcfg.people[1] + 1))
    for p in range(n_people):
        start = int(rng.integers(len(world.nodes)))
        route = random_route(world.nodes, world.edges, start, dcfg.person_speed_mps * (duration_s + 30.0), rng)
        kf = route_keyframes(world.nodes[route], walker, rng)
        kf[:, 0] -= float(rng.uniform(0.0, min(20.0, kf[-1, 0])))
        dyn.tracks.append(kf)
        if world.domain == Domain.LAB:
            dyn.people.append(_dyn("person", p, 0.0, 0.0, (0.0, 1.75), 0.5, rng))
    discs = []
    n_carts = int(rng.integers(dcfg.carts[0], dcfg.carts[1] + 1))
    products = [o for o in world.objects if o.cls == "product"]
    for c in range(n_carts):
        spot = _beside_path(world, rng, occ.distance_at, 0.6, dcfg.person_radius_m + 0.05)
        if spot is None:
            continue
        discs.append(spot)
        if world.domain == Domain.LAB:
            dyn.objects.append(_dyn("cart", c, spot[0], spot[1], (0.0, 0.95), 0.8, rng, slack=0.4))
        elif products:
            for k in range(int(rng.integers(3, 7))):
                src = products[int(rng.integers(len(products)))]
                dyn.objects.append(
                    WorldObject(
                        id=f"dyn_cart{c}_item{k}",
                        cls="product",
                        x=spot[0] + float(rng.normal(0, 0.08)),
                        y=spot[1] + float(rng.normal(0, 0.08)),
                        perm="D",
                        z=(0.55, 0.85),
                        width_m=0.2,
                        attributes=dict(src.attributes),
                        slack_m=0.4,
                        description=src.description,
                    )
                )
    dyn.discs = np.asarray(discs, dtype=np.float64).reshape(-1, 2)
    if world.domain == Domain.LAB:
        free_area = occ.free_area_m2
        chairs = [o for o in world.objects if o.cls == "chair"]
        desks_items = [o for o in world.objects if o.cls == "monitor"]
        n_clutter = int(rng.poisson(dcfg.clutter_per_100m2 * free_area / 100.0))
        for k in range(n_clutter):
            kind = ("jacket", "backpack", "mug")[int(rng.choice(3, p=[0.4, 0.35, 0.25]))]
            if kind == "jacket" and chairs:
                chair = chairs[int(rng.integers(len(chairs)))]
                dyn.objects.append(_dyn("jacket", k, chair.x, chair.y, (0.4, 1.0), 0.5, rng))
            elif kind == "backpack" and chairs:
                chair = chairs[int(rng.integers(len(chairs)))]
                ang = float(rng.uniform(-math.pi, math.pi))
                dyn.objects.append(
                    _dyn(
                        "backpack",
                        k,
                        chair.x + 0.35 * math.cos(ang),
                        chair.y + 0.35 * math.sin(ang),
                        (0.0, 0.45),
                        0.35,
                        rng,
                    )
                )
            elif desks_items:
                mon = desks_items[int(rng.integers(len(desks_items)))]
                facing = mon.normal if mon.normal is not None else 0.0
                dyn.objects.append(
                    _dyn(
                        "mug",
                        k,
                        mon.x + 0.3 * math.cos(facing),
                        mon.y + 0.3 * math.sin(facing) + float(rng.uniform(-0.4, 0.4)),
                        (0.75, 0.86),
                        0.1,
                        rng,
                        slack=0.8,
                    )
                )
    return dyn
