"""Scene strings: the visible items' descriptions joined into one text that the encoder embeds.

Map building (per pose cell), live queries and fine-tuning must all produce strings the same way,
so they all go through :func:`scene_items` + :func:`scene_string` (or the one-call
:func:`scene_string_from_annotation`). The format (``docs/perception.md``):

- lab item: its label, prefixed ``[Static] ``/``[Quasi-Static] ``/``[Dynamic] `` when tags are on;
- grocery item: ``product_name, brand, category`` (missing parts skipped), no tag;
- items joined with ``"; "``; whitespace collapsed, trailing ``.,;:`` trimmed, case kept;
- order: alphabetical by item text (case-folded), so the string does not depend on the viewpoint;
- at most ``max_items`` items: the nearest ones where depth is known (unknown depth counts as far);
- nothing visible gives ``""``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING

from vlmgloc.config import PerceptionConfig
from vlmgloc.errors import AnnotationError
from vlmgloc.perception.annotations import PERM_TAGS, Annotation, Box, GroceryAnnotation, LabAnnotation
from vlmgloc.perception.classes import grocery_category_of, lab_class_of
from vlmgloc.perception.filtering import filter_annotation

if TYPE_CHECKING:
    from vlmgloc.data import CameraModel

__all__ = [
    "SceneItem",
    "ITEM_SEPARATOR",
    "normalize_item_text",
    "item_string",
    "item_order_key",
    "scene_items",
    "scene_string",
    "parse_scene_string",
    "scene_string_from_annotation",
    "range_of_depth",
]

ITEM_SEPARATOR = "; "
_TRAILING = re.compile(r"[\s.,;:]+$")
_LEADING = re.compile(r"^[\s\-*\u2022.,;:]+")


@dataclass(frozen=True, slots=True)
class SceneItem:
    """One visible item of a scene: its description (without tag), permanence, generic class,
    bearing in the camera frame (radians, counter-clockwise positive) and ground-plane range (metres,
    from the box's z-depth, see :func:`range_of_depth`), where known."""

    text: str
    perm: str | None = None
    cls: str | None = None
    bearing: float | None = None
    depth: float | None = None


def normalize_item_text(text: str) -> str:
    """Collapse whitespace, turn ``;`` into ``,`` (``;`` separates items), trim edge punctuation."""
    return _normalized(text) if type(text) is str else _normalized.__wrapped__(str(text))


@lru_cache(maxsize=1 << 16)
def _normalized(text: str) -> str:
    """:func:`normalize_item_text` of a ``str`` (cached: map building normalizes the same texts again and again)."""
    collapsed = " ".join(text.replace(";", ",").split())
    return _LEADING.sub("", _TRAILING.sub("", collapsed))


def item_string(item: SceneItem, include_perm_tags: bool = True) -> str:
    """The item as it appears in a scene string (``[Quasi-Static] yellow metal cabinet``)."""
    text = normalize_item_text(item.text)
    if include_perm_tags and item.perm in PERM_TAGS:
        return f"[{PERM_TAGS[item.perm]}] {text}"
    return text


def _bearing(camera: CameraModel | None, box: Box | None) -> float | None:
    if camera is None or box is None:
        return None
    value = float(camera.bearing_of_box(box))
    return value if math.isfinite(value) else None


def range_of_depth(depth: float | None, bearing: float | None) -> float | None:
    """Ground-plane range of an item from its box depth.

    ``depth_m`` is what a depth camera measures: distance along the optical axis (z-depth), so an item
    at bearing ``b`` lies at range ``depth / cos(b)``. Without a bearing the depth is the best range
    estimate there is.
    """
    if depth is None or not math.isfinite(depth):
        return None
    if bearing is None:
        return float(depth)
    return float(depth) / max(math.cos(bearing), 1e-3)


def scene_items(annotation: Annotation, cfg: PerceptionConfig, camera: CameraModel | None = None) -> list[SceneItem]:
    """The items of an (already filtered) annotation, in annotation order.

    ``camera`` (a :class:`vlmgloc.data.CameraModel`) gives each boxed item its bearing. Items whose
    text normalizes to nothing are left out.
    """
    items: list[SceneItem] = []
    if isinstance(annotation, LabAnnotation):
        for obj in annotation.objects:
            text = normalize_item_text(obj.label)
            if text:
                bearing = _bearing(camera, obj.box)
                items.append(
                    SceneItem(text, obj.perm, lab_class_of(obj.label), bearing, range_of_depth(obj.depth_m, bearing))
                )
        return items
    if isinstance(annotation, GroceryAnnotation):
        for product in annotation.products:
            parts: list[str | None] = [product.product_name]
            if cfg.include_brand_category:
                parts += [product.brand, product.category]
            text = ", ".join(t for t in (normalize_item_text(p) for p in parts if p) if t)
            if text:
                cls = grocery_category_of(product.category) or grocery_category_of(product.product_name)
                bearing = _bearing(camera, product.box)
                items.append(SceneItem(text, None, cls, bearing, range_of_depth(product.depth_m, bearing)))
        return items
    raise AnnotationError(f"not an annotation: {type(annotation).__name__}")


def item_order_key(item: SceneItem) -> tuple[str, str, str]:
    """The order of (normalized) items in a scene string: case-folded text, text, permanence."""
    return (item.text.casefold(), item.text, item.perm or "")


def scene_string(
    items: Iterable[SceneItem],
    include_perm_tags: bool = True,
    max_items: int | None = None,
) -> str:
    """The unified scene string of ``items`` (deterministic for the same multiset of items).

    Item texts are normalized here too (idempotent), so hand-built items give the same string as
    items from :func:`scene_items`.
    """
    chosen = [
        item if item.text == (clean := normalize_item_text(item.text)) else replace(item, text=clean) for item in items
    ]
    chosen = [item for item in chosen if item.text]
    if max_items is not None and len(chosen) > max_items:
        chosen.sort(key=lambda it: (it.depth is None, it.depth if it.depth is not None else 0.0, *item_order_key(it)))
        chosen = chosen[: max(max_items, 0)]
    chosen.sort(key=item_order_key)
    return ITEM_SEPARATOR.join(item_string(item, include_perm_tags) for item in chosen)


def parse_scene_string(text: str) -> list[SceneItem]:
    """Items of a string written by :func:`scene_string` (tags back to permanence; untagged items have none).

    Lets map-side strings, which exist only as text, be perturbed like annotation items.
    """
    perm_of_tag = {f"[{tag}] ": perm for perm, tag in PERM_TAGS.items()}
    items: list[SceneItem] = []
    for part in text.split(ITEM_SEPARATOR) if text else []:
        perm = None
        for tag, code in perm_of_tag.items():
            if part.startswith(tag):
                perm, part = code, part[len(tag) :]
                break
        if part:
            items.append(SceneItem(part, perm))
    return items


def scene_string_from_annotation(
    annotation: Annotation, perception_cfg: PerceptionConfig, camera: CameraModel | None = None
) -> str:
    """Filter, list and join in one call: the scene string of one frame's annotation."""
    items = scene_items(filter_annotation(annotation, perception_cfg), perception_cfg, camera)
    return scene_string(
        items,
        include_perm_tags=perception_cfg.include_perm_tags,
        max_items=perception_cfg.max_scene_items,
    )
