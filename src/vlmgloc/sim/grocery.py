"""The procedural grocery store: identical double-sided gondolas, wall shelves, coolers, checkout.

Layout (x to the right, y to the back of the store)::

    +------------------------- back wall shelves -------------------------+
    |                         back cross aisle                            |
    | w |  |G0|  |G1|  |G2| ... |Gn|  | coolers (Frozen, Dairy, Beverages)|
    | a |  |  |  |  |  |  |     |  |  |                                   |
    | l |  aisles between identical gondolas (their scans look the same)  |
    | l |                  front cross aisle                              |
    |      entrance              checkout counters                        |
    +---------------------------------------------------------------------+

Each shelf face is cut into category sections (2-4 m); a category fills several sections in different
aisles; each section is stocked level by level with product blocks (one product's facings, 0.25-0.75 m
wide). Popular products are stocked a second time elsewhere and on the gondola end caps.

A larger store (``scaled_grocery_config(cfg, k)``, ``vlmgloc simulate --scale K``) is K x K blocks of
the default one: K times the gondolas across and K rows of gondolas front to back, separated by cross
aisles, with one set of perimeter shelves, coolers and checkout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vlmgloc.errors import ConfigError
from vlmgloc.sim.catalog import CATEGORIES, Product, draw_products
from vlmgloc.sim.config import GroceryWorldConfig
from vlmgloc.sim.world import GridCanvas, World, WorldObject

__all__ = [
    "make_grocery_world",
    "scaled_grocery_config",
    "stock_shelves",
    "ShelfFace",
    "SHELF_WEIGHTS",
    "product_object",
]

WALL_M = 0.15
COOLER_CATEGORIES = ("Frozen", "Dairy", "Beverages")
SHELF_WEIGHTS: dict[str, float] = {
    "Spices": 3.0,
    "Lentils": 2.2,
    "Snacks": 2.0,
    "Rice": 1.0,
    "Flour": 1.2,
    "Oil": 1.0,
    "Tea": 0.9,
    "Beverages": 0.6,
    "Sweets": 1.0,
    "Condiments": 1.4,
    "Frozen": 0.0,
    "Dairy": 0.0,
    "Personal Care": 0.9,
    "Household": 0.8,
    "Noodles": 0.6,
    "Ready-to-Eat": 1.2,
    "Biscuits": 1.0,
    "Dry Fruits": 0.8,
    "Pooja Items": 0.5,
    "Papad": 0.5,
}
"""Relative shelf space per category outside the coolers (spices, lentils and snacks largest)."""


@dataclass(frozen=True)
class ShelfFace:
    """A straight shelf face from (x0, y0) to (x1, y1); products face direction ``normal``."""

    x0: float
    y0: float
    x1: float
    y1: float
    normal: float
    kind: str

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def point(self, s: float) -> tuple[float, float]:
        f = s / self.length
        return (self.x0 + f * (self.x1 - self.x0), self.y0 + f * (self.y1 - self.y0))


def product_object(
    obj_id: str,
    product: Product,
    x: float,
    y: float,
    level: float,
    width: float,
    normal: float | None,
    rng: np.random.Generator,
) -> WorldObject:
    """A block of one product's facings on a shelf (or a package in a cart when ``normal`` is None)."""
    height = float(rng.uniform(0.18, 0.32))
    return WorldObject(
        id=obj_id,
        cls="product",
        x=x,
        y=y,
        perm="QS",
        z=(level, level + height),
        width_m=width,
        normal=normal,
        slack_m=0.06,
        attributes={
            "product_name": product.name,
            "brand": product.brand,
            "category": product.category,
            "base": product.base,
            "size": product.size,
            "colour": product.colour,
            "sku": product.product_id,
        },
        description=f"{product.name}, {product.brand}, {product.category}",
    )


def _sections(face: ShelfFace, lengths: tuple[float, float], rng: np.random.Generator) -> list[tuple[float, float]]:
    """Cut a face into consecutive (start, end) sections of random length."""
    cuts = [0.0]
    while face.length - cuts[-1] > lengths[1]:
        cuts.append(cuts[-1] + float(rng.uniform(*lengths)))
    cuts.append(face.length)
    return list(zip(cuts[:-1], cuts[1:]))


def _category_sequence(n_sections: int, rng: np.random.Generator) -> list[str]:
    """Categories for ``n_sections`` shelf sections: proportional to shelf space, each in >= 2 places,
    runs of the same category kept adjacent (a store groups a category), runs shuffled."""
    names = [c for c in CATEGORIES if SHELF_WEIGHTS[c] > 0]
    weights = np.array([SHELF_WEIGHTS[c] for c in names])
    counts = np.maximum(2, np.floor(weights / weights.sum() * n_sections)).astype(int)
    while counts.sum() > n_sections and counts.max() > 2:
        counts[int(np.argmax(counts))] -= 1
    while counts.sum() < n_sections:
        counts[int(rng.choice(len(names), p=weights / weights.sum()))] += 1
    runs: list[list[str]] = []
    for name, count in zip(names, counts):
        # split a category into 2-3 runs so it appears in several aisles
        n_runs = min(int(count), 2 if count < 5 else 3)
        sizes = np.full(n_runs, count // n_runs)
        sizes[: count % n_runs] += 1
        runs.extend([[name] * int(s) for s in sizes])
    order = rng.permutation(len(runs))
    sequence = [c for i in order for c in runs[int(i)]]
    return sequence[:n_sections]


def stock_shelves(
    faces: list[ShelfFace],
    coolers: list[ShelfFace],
    endcaps: list[ShelfFace],
    cfg: GroceryWorldConfig,
    rng: np.random.Generator,
) -> list[WorldObject]:
    """Products on shelf faces: each face cut into category sections stocked level by level with product
    blocks, the coolers with frozen / dairy / beverages, the end caps with popular products.

    The geometry comes from the caller (the procedural store, or a real map's racks in
    :mod:`vlmgloc.sim.floorplan`); the draws follow the faces' order, so the same faces and seed give
    the same stock.
    """
    face_sections = [(f, s) for f in faces for s in _sections(f, cfg.section_length_m, rng)]
    categories = _category_sequence(len(face_sections), rng)
    all_sections = [(f, s, c) for (f, s), c in zip(face_sections, categories)]
    for cooler in coolers:
        cooler_sections = _sections(cooler, cfg.section_length_m, rng)
        cooler_cats = [COOLER_CATEGORIES[i % len(COOLER_CATEGORIES)] for i in range(len(cooler_sections))]
        all_sections += [(cooler, s, c) for s, c in zip(cooler_sections, cooler_cats)]

    # lay out blocks first, then draw as many distinct products per category as the blocks need
    slots: list[tuple[ShelfFace, float, float, float, str]] = []  # face, centre s, width, level, category
    for face, (s0, s1), category in all_sections:
        for level in cfg.shelf_levels:
            s = s0
            while s1 - s > 0.15:
                width = min(float(rng.uniform(*cfg.block_width_m)), s1 - s)
                slots.append((face, s + 0.5 * width, width, level, category))
                s += width
    need: dict[str, int] = {}
    for *_, category in slots:
        need[category] = need.get(category, 0) + 1
    if cfg.n_products is not None and sum(need.values()) > cfg.n_products:
        scale = cfg.n_products / sum(need.values())
        need = {c: max(3, int(round(k * scale))) for c, k in need.items()}
    products = draw_products(need, rng)
    pools: dict[str, list[Product]] = {c: [] for c in CATEGORIES}
    for product in products:
        pools[product.category].append(product)
    order = {c: list(rng.permutation(len(p))) for c, p in pools.items() if p}
    n_popular = int(round(cfg.popular_fraction * len(products)))
    popular = [products[int(i)] for i in rng.choice(len(products), size=n_popular, replace=False)] if n_popular else []

    objects: list[WorldObject] = []
    used: dict[str, int] = {c: 0 for c in CATEGORIES}
    popular_cursor = 0
    for face, s, width, level, category in slots:
        pool = pools[category]
        if popular and rng.random() < 0.5 * cfg.popular_fraction:
            same = [p for p in popular if p.category == category]
            product = (
                same[popular_cursor % len(same)] if same else pool[int(order[category][used[category] % len(pool)])]
            )
            popular_cursor += 1
        else:
            product = pool[int(order[category][used[category] % len(pool)])]
            used[category] += 1
        x, y = face.point(s)
        objects.append(product_object(f"p{len(objects):04d}", product, x, y, level, width, face.normal, rng))
    for face in endcaps:
        for level in cfg.shelf_levels[1:4]:
            s = 0.0
            while face.length - s > 0.15 and popular:
                width = min(float(rng.uniform(*cfg.block_width_m)), face.length - s)
                product = popular[int(rng.integers(len(popular)))]
                x, y = face.point(s + 0.5 * width)
                objects.append(product_object(f"p{len(objects):04d}", product, x, y, level, width, face.normal, rng))
                s += width
    return objects


def scaled_grocery_config(cfg: GroceryWorldConfig, k: int) -> GroceryWorldConfig:
    """``cfg`` grown to K x K blocks: K times the width and gondolas, K gondola rows (area about K^2)."""
    if k < 1:
        raise ConfigError(f"the store scale must be >= 1, got {k}")
    if k == 1:
        return cfg
    row_length = cfg.height_m - WALL_M - cfg.wall_shelf_depth_m - cfg.back_aisle_m - cfg.front_zone_m
    rows = cfg.gondola_rows * k
    height = cfg.height_m + (rows - cfg.gondola_rows) * (row_length / cfg.gondola_rows + cfg.back_aisle_m)
    return cfg.model_copy(
        update={
            "width_m": cfg.width_m * k,
            "n_gondolas": cfg.n_gondolas * k,
            "gondola_rows": rows,
            "height_m": round(height, 2),
        }
    )


def make_grocery_world(cfg: GroceryWorldConfig, rng: np.random.Generator) -> World:
    """Build a store from ``cfg`` with random stock drawn from ``rng`` (the geometry is deterministic)."""
    W, H, t = cfg.width_m, cfg.height_m, WALL_M
    ws, gd = cfg.wall_shelf_depth_m, cfg.gondola_depth_m
    n = cfg.n_gondolas
    res = 0.05
    # aisle widths snapped to the grid so every gondola rasterizes identically (same cells, same scans)
    aisle = math.floor((W - 2 * t - 2 * ws - n * gd) / (n + 1) / res + 1e-9) * res
    side = round(0.5 * (W - 2 * t - 2 * ws - n * gd - (n + 1) * aisle) / res) * res
    if aisle < 1.0:
        raise ConfigError(f"{n} gondolas of {gd} m do not fit in {W} m with aisles >= 1 m (got {aisle:.2f} m)")
    g_y0 = cfg.front_zone_m
    g_y1 = H - t - ws - cfg.back_aisle_m
    n_rows = cfg.gondola_rows
    row_length = (g_y1 - g_y0 - (n_rows - 1) * cfg.back_aisle_m) / n_rows
    if row_length < 2.0:
        raise ConfigError("the store is too shallow for gondolas: enlarge height_m or shrink the aisles")
    # (start, end) in y of each gondola row
    rows = [
        (g_y0 + r * (row_length + cfg.back_aisle_m), g_y0 + r * (row_length + cfg.back_aisle_m) + row_length)
        for r in range(n_rows - 1)
    ] + [(g_y0 + (n_rows - 1) * (row_length + cfg.back_aisle_m), g_y1)]

    canvas = GridCanvas(W, H)
    canvas.free(0.0, 0.0, W, H)
    for x0, y0, x1, y1 in ((0, 0, W, t), (0, H - t, W, H), (0, 0, t, H), (W - t, 0, W, H)):
        canvas.wall(x0, y0, x1, y1)
    canvas.wall(t, g_y0, t + ws, H - t)  # left wall shelves
    canvas.wall(W - t - ws, g_y0, W - t, H - t)  # right wall coolers
    canvas.wall(t, H - t - ws, W - t, H - t)  # back wall shelves
    gondola_x = [t + ws + side + aisle + i * (gd + aisle) for i in range(n)]
    for gx in gondola_x:
        for r0, r1 in rows:
            canvas.wall(gx, r0, gx + gd, r1)
    counters = [(W * 0.58, 0.9, W * 0.58 + 1.9, 1.6), (W * 0.74, 0.9, W * 0.74 + 1.9, 1.6)]
    for rect in counters:
        canvas.wall(*rect)
    canvas.wall(W * 0.42, 0.9, W * 0.42 + 1.2, 1.5)  # a produce / promo table near the entrance

    faces: list[ShelfFace] = []
    faces.append(ShelfFace(t + ws, g_y0, t + ws, H - t - ws, 0.0, "wall"))
    for gx in gondola_x:
        for r0, r1 in rows:
            faces.append(ShelfFace(gx, r0, gx, r1, math.pi, "gondola"))
            faces.append(ShelfFace(gx + gd, r0, gx + gd, r1, 0.0, "gondola"))
    faces.append(ShelfFace(t + ws, H - t - ws, W - t - ws, H - t - ws, -math.pi / 2, "wall"))
    cooler = ShelfFace(W - t - ws, g_y0, W - t - ws, H - t - ws, math.pi, "cooler")
    endcaps = []
    if cfg.endcaps:
        for gx in gondola_x:
            for r0, r1 in rows:
                endcaps.append(ShelfFace(gx, r0, gx + gd, r0, -math.pi / 2, "endcap"))
                endcaps.append(ShelfFace(gx, r1, gx + gd, r1, math.pi / 2, "endcap"))

    objects = stock_shelves(faces, [cooler], endcaps, cfg, rng)

    # waypoint graph: one lane per aisle (front, middle, back) and the two cross aisles
    aisle_x = [t + ws + side + 0.5 * aisle + i * (gd + aisle) for i in range(n + 1)]
    aisle_x[0] -= 0.5 * side
    aisle_x[-1] += 0.5 * side
    front_y = g_y0 - 0.9
    cross_y = [r1 + 0.5 * cfg.back_aisle_m for _, r1 in rows]  # the last one is the back cross aisle
    nodes: list[tuple[float, float]] = []
    edges: list[tuple[int, int]] = []
    look: list[int] = []
    front_ids: list[int] = []
    cross_ids: list[list[int]] = [[] for _ in rows]
    for x in aisle_x:
        base = len(nodes)
        nodes.append((x, front_y))
        lane_cross = []
        for r, (r0, r1) in enumerate(rows):
            mids = np.linspace(r0 + 1.0, r1 - 1.0, max(1, int(round((r1 - r0) / 3.0))))
            look.extend(range(len(nodes), len(nodes) + len(mids)))
            nodes.extend((x, float(y)) for y in mids)
            lane_cross.append(len(nodes))
            nodes.append((x, cross_y[r]))
        ids = list(range(base, len(nodes)))
        edges.extend(zip(ids[:-1], ids[1:]))
        front_ids.append(ids[0])
        for r, node in enumerate(lane_cross):
            cross_ids[r].append(node)
    edges.extend(zip(front_ids[:-1], front_ids[1:]))
    for ids in cross_ids:
        edges.extend(zip(ids[:-1], ids[1:]))
    entrance = len(nodes)
    nodes.append((aisle_x[1] + 0.5, 1.0))
    edges.append((entrance, front_ids[1]))
    checkout = len(nodes)
    nodes.append((counters[0][0] + 2.2, 2.2))
    nearest = int(np.argmin([abs(aisle_x[i] - nodes[checkout][0]) for i in range(len(aisle_x))]))
    edges.append((checkout, front_ids[nearest]))

    regions = {
        f"aisle_{i}": (x - 0.5 * aisle, g_y0, x + 0.5 * aisle, g_y1)
        for i, x in enumerate(
            aisle_x[:1] + [t + ws + side + 0.5 * aisle + i * (gd + aisle) for i in range(1, n)] + aisle_x[-1:]
        )
    }
    regions.update(
        {
            f"gondola_{i}" + (f"_row_{r}" if n_rows > 1 else ""): (gx, r0, gx + gd, r1)
            for i, gx in enumerate(gondola_x)
            for r, (r0, r1) in enumerate(rows)
        }
    )
    regions["checkout"] = (counters[0][0], 0.9, counters[1][2], 1.6)
    return World(
        domain="grocery",
        structure=canvas.grid,
        resolution=canvas.resolution,
        origin=canvas.origin,
        objects=objects,
        nodes=np.asarray(nodes, dtype=np.float64),
        edges=edges,
        look_nodes=look,
        size_m=(W, H),
        regions=regions,
    )
