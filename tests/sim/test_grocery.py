"""The grocery world: stocked like a real store, waypoints in free space, aisles aliased for a laser."""

from __future__ import annotations

import collections
import math

import numpy as np

from vlmgloc.sim.catalog import PAPER_CATEGORIES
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
    assert sum(1 for c in counts.values() if c > 1) >= 10            # popular items stocked twice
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
