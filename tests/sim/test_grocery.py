"""The grocery world: stocked like a real store, waypoints in free space, aisles aliased for a laser."""

from __future__ import annotations

import collections
import math

import numpy as np
import pytest

from vlmgloc.sim.catalog import PAPER_CATEGORIES
from vlmgloc.sim.config import GroceryWorldConfig
from vlmgloc.sim.grocery import make_grocery_world
from vlmgloc.sim.trajectory import euler_tour


def test_grocery_is_stocked_like_a_real_store(grocery) -> None:
    products = [o for o in grocery.objects if o.cls == "product"]
    names = {o.attributes["product_name"] for o in products}
    brands = {o.attributes["brand"] for o in products}
    categories = {o.attributes["category"] for o in products}
    assert len(names) >= 300
    assert len(brands) >= 20
    assert set(PAPER_CATEGORIES) <= categories
    assert all(o.normal is not None for o in products)
    counts = collections.Counter(o.attributes["product_name"] for o in products)
    assert sum(1 for c in counts.values() if c > 1) >= 10  # popular items stocked twice
    # the same category in several aisles
    aisle_of = {}
    for o in products:
        for name, (x0, y0, x1, y1) in grocery.regions.items():
            if name.startswith("aisle_") and x0 - 0.7 <= o.x <= x1 + 0.7 and y0 <= o.y <= y1:
                aisle_of.setdefault(o.attributes["category"], set()).add(name)
    assert sum(1 for a in aisle_of.values() if len(a) >= 2) >= 8
    area = grocery.size_m[0] * grocery.size_m[1]
    assert 280 <= area <= 380


def test_grocery_waypoints_are_in_free_space(grocery) -> None:
    occ = grocery.occupancy()
    assert (occ.distance_at(grocery.nodes) >= 0.4).all()
    tour = euler_tour(len(grocery.nodes), grocery.edges, 0, np.random.default_rng(1))
    assert len(tour) == 2 * len(grocery.edges) + 1
    steps = collections.Counter(zip(tour[:-1], tour[1:]))
    assert all(steps[(a, b)] == 1 and steps[(b, a)] == 1 for a, b in grocery.edges)


def test_scans_in_different_aisles_are_nearly_identical(grocery) -> None:
    """The aliasing that defeats AMCL: the same relative pose in two interior aisles scans the same."""
    occ = grocery.occupancy()
    aisles = sorted((v for k, v in grocery.regions.items() if k.startswith("aisle_")), key=lambda r: r[0])
    bearings = np.radians(np.linspace(-30, 30, 64))
    a, b = aisles[2], aisles[4]
    sims = []
    rng = np.random.default_rng(2)
    for _ in range(40):
        # a shopper in the aisle's middle part, phone towards either shelf (+-60 deg)
        fx, fy = rng.uniform(0.3, 0.7), rng.uniform(0.25, 0.75)
        theta = rng.choice([0.0, math.pi]) + rng.uniform(-math.pi / 3, math.pi / 3)
        pa = [a[0] + fx * (a[2] - a[0]), a[1] + fy * (a[3] - a[1]), theta]
        pb = [b[0] + fx * (b[2] - b[0]), b[1] + fy * (b[3] - b[1]), theta]
        ra, rb = occ.raycast(np.array([pa, pb]), bearings, 5.0, unknown_blocks=True)
        sims.append(np.mean(np.abs(ra - rb) < 0.05))
    assert np.mean(sims) > 0.95


def test_scaled_grocery_is_k_by_k_blocks() -> None:
    """K = 2: twice the width and gondolas, two gondola rows with a cross aisle; waypoints connected and free."""
    from vlmgloc.errors import ConfigError
    from vlmgloc.sim.grocery import scaled_grocery_config

    base = GroceryWorldConfig()
    assert scaled_grocery_config(base, 1) is base
    with pytest.raises(ConfigError, match="scale must be >= 1"):
        scaled_grocery_config(base, 0)
    cfg = scaled_grocery_config(base, 2)
    assert (cfg.width_m, cfg.n_gondolas, cfg.gondola_rows) == (50.0, 14, 2)
    # one gondola row of the default store (13 - 0.15 - 0.6 - 1.8 - 3.6 = 6.85 m) plus a 1.8 m cross aisle
    assert cfg.height_m == pytest.approx(13.0 + 6.85 + 1.8)
    world = make_grocery_world(cfg, np.random.default_rng(0))
    gondolas = [name for name in world.regions if name.startswith("gondola_")]
    assert len(gondolas) == 28 and "gondola_13_row_1" in gondolas
    (r0_lo, _, _, r0_top), (_, r1_bottom, _, _) = world.regions["gondola_0_row_0"], world.regions["gondola_0_row_1"]
    assert r1_bottom - r0_top == pytest.approx(cfg.back_aisle_m)  # the cross aisle between the rows
    occ = world.occupancy()
    assert (occ.distance_at(world.nodes) >= 0.4).all()
    tour = euler_tour(len(world.nodes), world.edges, 0, np.random.default_rng(1))
    assert set(tour) == set(range(len(world.nodes)))  # one connected waypoint graph
    x_mid = 0.5 * (r0_lo + world.regions["gondola_0_row_0"][2])
    assert occ.is_free(np.array([[x_mid, 0.5 * (r0_top + r1_bottom)]]))[0]  # walkable between the rows
    assert not occ.is_free(np.array([[x_mid, r0_top - 1.0]]))[0]  # inside the gondola
    default = make_grocery_world(base, np.random.default_rng(0))
    assert len(world.objects) > 3 * len(default.objects)
