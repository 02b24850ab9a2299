"""The month-later change: quasi-static objects moved, removed or added; static structure untouched.

The paper's lab test runs were recorded a month after mapping, after "bikes, whiteboards, robots,
computer equipment, and chairs were moved or introduced". Here a share of the movable quasi-static
objects is swapped with another of its class (chairs trading cubicles), shifted to a nearby free
spot (or along its wall), removed, or newly added beside a path; whiteboard notes, monitor screens
and door states change too. Moved furniture changes what the lidar sees (the true occupancy),
while the published map stays the mapping one. Nothing may end up blocking a waypoint edge.
Applied to a grocery, products are re-shelved (swapped), sold out (removed) or new (added in a
sold-out slot).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain
from vlmgloc.sim.catalog import CATALOGUE
from vlmgloc.sim.config import ChangeConfig
from vlmgloc.sim.lab_vocab import MONITOR_STATES, WHITEBOARD_NOTES, canonical_description, draw_attributes
from vlmgloc.sim.world import World, WorldObject

__all__ = ["ChangeLog", "apply_month_change", "change_series_config", "NEW_LAB_CLASSES", "REMOVED_SHARE"]

REMOVED_SHARE = 0.25
"""Of a change series' changed objects, this share is removed (sold out) and the rest moved (re-shelved)."""

NEW_LAB_CLASSES: dict[str, tuple[tuple[float, float], float, tuple[float, float] | None]] = {
    "box": ((0.0, 0.5), 0.5, (0.5, 0.5)),
    "chair": ((0.0, 1.1), 0.6, None),
    "bike": ((0.0, 1.05), 1.7, (1.7, 0.45)),
    "robot": ((0.0, 0.6), 0.65, (0.65, 0.45)),
    "plant": ((0.0, 1.0), 0.4, None),
    "bin": ((0.0, 0.8), 0.4, (0.4, 0.4)),
    "computer": ((0.0, 0.45), 0.25, (0.25, 0.45)),
}
"""Classes a month can bring in: (z extent, width, footprint (length, depth) or None)."""


@dataclass
class ChangeLog:
    """What changed, by object id (kept in ``sim/world_test.json`` for debugging)."""

    moved: list[dict[str, Any]] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)
    state_changed: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"moved": self.moved, "removed": self.removed, "added": self.added, "state_changed": self.state_changed}


def _segment_blocked(
    distance_at: Callable[[NDArray[np.float64]], NDArray[np.float64]], a: np.ndarray, b: np.ndarray, clearance: float
) -> bool:
    n = max(2, int(np.linalg.norm(b - a) / 0.05) + 1)
    pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
    return bool(np.any(distance_at(pts) < clearance))


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    u = float(np.clip(np.dot(p - a, d) / max(float(np.dot(d, d)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + u * d)))


def _place(obj: WorldObject, x: float, y: float, normal: float | None) -> None:
    obj.x, obj.y = x, y
    if obj.footprint is not None and normal is not None and obj.normal is not None:
        length, depth, yaw = obj.footprint
        obj.footprint = (length, depth, yaw + (normal - obj.normal))
    obj.normal = normal


def _shift(
    obj: WorldObject,
    world: World,
    distance_at: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    rng: np.random.Generator,
) -> bool:
    """Move ``obj`` 0.5-2.5 m to a free spot (along its wall when it stands against one)."""
    radius = 0.5 * math.hypot(obj.footprint[0], obj.footprint[1]) if obj.footprint else 0.15
    for _ in range(25):
        step = float(rng.uniform(0.5, 2.5)) * (1 if rng.random() < 0.5 else -1)
        if obj.normal is not None:
            tx, ty = -math.sin(obj.normal), math.cos(obj.normal)
            x, y = obj.x + step * tx, obj.y + step * ty
            behind = np.array([[x - 0.15 * math.cos(obj.normal), y - 0.15 * math.sin(obj.normal)]])
            front = np.array([[x + (radius + 0.1) * math.cos(obj.normal), y + (radius + 0.1) * math.sin(obj.normal)]])
            if float(distance_at(behind)[0]) <= 0.2 and float(distance_at(front)[0]) >= 0.1:
                _place(obj, x, y, obj.normal)
                return True
        else:
            ang = float(rng.uniform(-math.pi, math.pi))
            x, y = obj.x + abs(step) * math.cos(ang), obj.y + abs(step) * math.sin(ang)
            if float(distance_at(np.array([[x, y]]))[0]) >= radius + 0.05:
                _place(obj, x, y, None)
                return True
    return False


def _change_state(obj: WorldObject, rng: np.random.Generator) -> dict[str, Any] | None:
    before = dict(obj.attributes)
    if obj.cls == "whiteboard":
        if obj.attributes.get("text") and rng.random() < 0.4:
            obj.attributes.pop("text")
            obj.attributes["state"] = "mostly erased"
        else:
            obj.attributes["text"] = str(WHITEBOARD_NOTES[int(rng.integers(len(WHITEBOARD_NOTES)))])
            obj.attributes["text_scale"] = 1.0
    elif obj.cls == "monitor":
        obj.attributes["state"] = str(MONITOR_STATES[int(rng.integers(len(MONITOR_STATES)))])
    elif obj.cls in ("door", "tv"):
        options = ("open", "propped open", "half open") if obj.cls == "door" else ("showing slides", "screen off")
        obj.attributes["state"] = str(options[int(rng.integers(len(options)))])
    else:
        return None
    obj.description = canonical_description(obj.attributes) if obj.cls != "product" else obj.description
    if before == obj.attributes:
        return None
    return {
        "id": obj.id,
        "before": before.get("text", before.get("state")),
        "after": obj.attributes.get("text", obj.attributes.get("state")),
    }


def _new_product(slot: WorldObject, index: int, rng: np.random.Generator, stocked: set[str]) -> WorldObject:
    category = slot.attributes["category"]
    spec = CATALOGUE[category]
    for _ in range(30):
        brand = str(spec.brands[int(rng.integers(len(spec.brands)))])
        base = str(spec.bases[int(rng.integers(len(spec.bases)))])
        if f"{brand} {base}" not in stocked:
            break
    attrs = {
        **slot.attributes,
        "brand": brand,
        "base": base,
        "product_name": f"{brand} {base}",
        "sku": f"new{index:04d}",
    }
    return WorldObject(
        id=f"new_p{index:04d}",
        cls="product",
        x=slot.x,
        y=slot.y,
        perm="QS",
        z=slot.z,
        width_m=slot.width_m,
        normal=slot.normal,
        attributes=attrs,
        slack_m=slot.slack_m,
        description=f"{brand} {base}, {brand}, {category}",
    )


def change_series_config(base: ChangeConfig, domain: str, fraction: float) -> ChangeConfig:
    """The change of a change series: ``fraction`` of the movable quasi-static objects moved or removed.

    A quarter of the changed objects are removed and the rest moved (about: the partner of a swap is
    counted as moved, and a move that would block a route is undone) (lab: swapped with another of their
    class or shifted nearby; grocery: a restock, products re-shelved where another product stood); a lab
    gets new objects for a third of the removed ones, a grocery refills every sold-out slot with a new
    product. Door, monitor and whiteboard states change as in ``base``.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"change fraction must be within 0..1, got {fraction}")
    removed = REMOVED_SHARE * fraction
    added = removed if domain == Domain.GROCERY else removed / 3.0
    # a swap moves its partner too: products always swap, lab objects half of the time
    objects_per_move = 2.0 if domain == Domain.GROCERY else 1.5
    return base.model_copy(
        update={
            "move_fraction": (fraction - removed) / objects_per_move,
            "remove_fraction": removed,
            "add_fraction": added,
        }
    )


def apply_month_change(world: World, cfg: ChangeConfig, rng: np.random.Generator) -> tuple[World, ChangeLog]:
    """A copy of ``world`` a month later, and the log of what changed."""
    new = world.copy()
    log = ChangeLog()
    structure = new.structure_map()
    original = {o.id: (o.x, o.y, o.normal, o.footprint) for o in new.objects}
    movable = [o for o in new.objects if o.perm == "QS" and o.cls in cfg.movable_classes]
    order = [movable[int(i)] for i in rng.permutation(len(movable))]
    n_move = int(round(cfg.move_fraction * len(order)))
    n_remove = int(round(cfg.remove_fraction * len(order)))
    n_add = int(round(cfg.add_fraction * len(order)))
    moved_ids: set[str] = set()
    to_move = order[:n_move]
    to_remove = order[n_move : n_move + n_remove]
    removed_ids = {o.id for o in to_remove}
    for obj in to_move:
        if obj.id in moved_ids:
            continue
        partners = [
            o
            for o in movable
            if o.cls == obj.cls and o.id != obj.id and o.id not in moved_ids and o.id not in removed_ids
        ]
        if partners and (obj.cls == "product" or rng.random() < 0.5):
            other = partners[int(rng.integers(len(partners)))]
            a, b = (obj.x, obj.y, obj.normal), (other.x, other.y, other.normal)
            _place(obj, *b)
            _place(other, *a)
            moved_ids.update((obj.id, other.id))
        elif obj.cls != "product" and _shift(obj, new, structure.distance_at, rng):
            moved_ids.add(obj.id)
    new.objects = [o for o in new.objects if o.id not in removed_ids]
    log.removed = sorted(removed_ids)

    added: list[WorldObject] = []
    if world.domain == Domain.GROCERY:
        stocked = {o.attributes["product_name"] for o in new.objects if o.cls == "product"}
        slots = [o for o in to_remove if o.cls == "product"]
        for k, slot in enumerate(slots[:n_add]):
            added.append(_new_product(slot, k, rng, stocked))
    else:
        occ = new.occupancy()
        classes = list(NEW_LAB_CLASSES)
        for k in range(n_add):
            cls = classes[int(rng.integers(len(classes)))]
            z, width, fp = NEW_LAB_CLASSES[cls]
            for _ in range(20):
                start, end = new.edges[int(rng.integers(len(new.edges)))]
                p, q = new.nodes[start], new.nodes[end]
                d = q - p
                length = float(np.hypot(*d))
                if length < 1e-6:
                    continue
                side = np.array([-d[1], d[0]]) / length * (0.75 if rng.random() < 0.5 else -0.75)
                point = p + float(rng.uniform(0.2, 0.8)) * d + side
                radius = 0.5 * math.hypot(*fp) if fp else 0.2
                if float(occ.distance_at(point[None])[0]) >= radius + 0.05:
                    attrs = draw_attributes(cls, rng)
                    yaw = math.atan2(d[1], d[0])
                    added.append(
                        WorldObject(
                            id=f"new_{cls}_{k:02d}",
                            cls=cls,
                            x=float(point[0]),
                            y=float(point[1]),
                            perm="QS",
                            z=z,
                            width_m=width,
                            attributes=attrs,
                            footprint=None if fp is None else (fp[0], fp[1], yaw),
                            slack_m=0.5 * (fp[1] if fp else 0.0) + 0.1,
                            description=canonical_description(attrs),
                        )
                    )
                    break
    new.objects.extend(added)

    # nothing may block a waypoint edge: undo the changes that do
    changed = moved_ids | {o.id for o in added}
    for _ in range(50):
        occ = new.occupancy()
        blocked = [
            (new.nodes[a], new.nodes[b])
            for a, b in new.edges
            if _segment_blocked(occ.distance_at, new.nodes[a], new.nodes[b], 0.3)
        ]
        if not blocked:
            break
        culprits = {
            o.id
            for o in new.objects
            if o.id in changed
            and o.footprint is not None
            and any(_point_segment_distance(np.array([o.x, o.y]), p, q) < 1.5 for p, q in blocked)
        }
        if not culprits:
            break
        for obj in list(new.objects):
            if obj.id not in culprits:
                continue
            if obj.id in original:
                x, y, normal, footprint = original[obj.id]
                obj.x, obj.y, obj.normal, obj.footprint = x, y, normal, footprint
                moved_ids.discard(obj.id)
            else:
                new.objects.remove(obj)
            changed.discard(obj.id)
    by_id = new.by_id()
    log.added = sorted(o.id for o in added if o.id in by_id)
    for oid in sorted(moved_ids):
        obj = by_id[oid]
        x, y, *_ = original[oid]
        if math.hypot(obj.x - x, obj.y - y) > 1e-6:
            log.moved.append({"id": oid, "from": [round(x, 3), round(y, 3)], "to": [round(obj.x, 3), round(obj.y, 3)]})
    stateful = [o for o in new.objects if o.cls in ("whiteboard", "monitor", "door", "tv")]
    n_state = int(round(cfg.state_change_fraction * len(stateful)))
    for i in rng.permutation(len(stateful))[:n_state]:
        entry = _change_state(stateful[int(i)], rng)
        if entry is not None:
            log.state_changed.append(entry)
    return new, log
