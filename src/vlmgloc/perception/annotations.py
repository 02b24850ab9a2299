"""Typed VLM annotations (lab objects, grocery products) and their dataset-contract dicts.

Two schemas come from the dataset contract (``docs/dataset-format.md``):

- lab: ``{"objects": [{"box": [y1, x1, y2, x2], "label", "perm": "S"|"QS"|"D", "conf", "depth_m"?}]}``
  (the paper's prompt asks for the bare array, so a top-level list is accepted too);
- grocery: ``{"products": [{"id", "product_name", "brand", "category", "is_blurry", "box", "depth_m"}],
  "suitable_for_localization": bool}``.

:func:`annotation_to_dict` writes an annotation in that schema; reading one back (leniently, like a
raw VLM answer) is :func:`vlmgloc.perception.parsing.annotation_from_dict`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from vlmgloc.categories import Domain, Perm, choices
from vlmgloc.errors import AnnotationError

__all__ = [
    "Perm",
    "PERM_CODES",
    "PERM_TAGS",
    "Box",
    "LabObject",
    "GroceryProduct",
    "LabAnnotation",
    "GroceryAnnotation",
    "Annotation",
    "annotation_to_dict",
    "check_domain",
    "empty_annotation",
]

PERM_CODES: tuple[Perm, ...] = tuple(Perm)
PERM_TAGS: dict[str, str] = {perm: perm.tag for perm in Perm}
Box = tuple[float, float, float, float]
"""``(y1, x1, y2, x2)`` in normalized 0-1000 image coordinates, y1 <= y2 and x1 <= x2."""


@dataclass(frozen=True, slots=True)
class LabObject:
    """One lab/office detection: box (0-1000, ``[y1, x1, y2, x2]``), rich label, permanence, confidence.

    ``is_blurry`` is set when the VLM tagged the object ``[Blurry]`` (or gave ``is_blurry: true``);
    it is not part of the paper's lab schema and is written back only when true.
    """

    box: Box | None
    label: str
    perm: Perm
    conf: float
    depth_m: float | None = None
    is_blurry: bool = False


@dataclass(frozen=True, slots=True)
class GroceryProduct:
    """One grocery product crop as the VLM identified it."""

    id: str
    product_name: str
    brand: str | None
    category: str | None
    is_blurry: bool
    box: Box | None = None
    depth_m: float | None = None


@dataclass(frozen=True, slots=True)
class LabAnnotation:
    """All objects the VLM reported in one lab frame."""

    objects: tuple[LabObject, ...] = ()
    domain: Literal["lab"] = field(default="lab", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(self.objects))


@dataclass(frozen=True, slots=True)
class GroceryAnnotation:
    """All products the VLM identified in one grocery frame's crop grid."""

    products: tuple[GroceryProduct, ...] = ()
    suitable_for_localization: bool = True
    domain: Literal["grocery"] = field(default="grocery", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "products", tuple(self.products))


Annotation = LabAnnotation | GroceryAnnotation


def check_domain(domain: str) -> None:
    """Raise :class:`AnnotationError` unless ``domain`` is an annotation domain ("lab" or "grocery")."""
    if domain not in tuple(Domain):
        raise AnnotationError(f"unknown annotation domain '{domain}' (choose {choices(Domain)})")


def empty_annotation(domain: str) -> Annotation:
    """An annotation with nothing in it (grocery: not suitable for localization)."""
    check_domain(domain)
    return LabAnnotation(()) if domain == Domain.LAB else GroceryAnnotation((), suitable_for_localization=False)


def annotation_to_dict(annotation: Annotation) -> dict[str, Any]:
    """The annotation in the dataset contract's schema (JSON-ready; inverse of :func:`annotation_from_dict`)."""
    if isinstance(annotation, LabAnnotation):
        objects = []
        for obj in annotation.objects:
            entry: dict[str, Any] = {}
            if obj.box is not None:
                entry["box"] = [float(v) for v in obj.box]
            entry.update(label=obj.label, perm=obj.perm, conf=float(obj.conf))
            if obj.depth_m is not None:
                entry["depth_m"] = float(obj.depth_m)
            if obj.is_blurry:
                entry["is_blurry"] = True
            objects.append(entry)
        return {"objects": objects}
    if isinstance(annotation, GroceryAnnotation):
        products = [
            {
                "id": p.id,
                "product_name": p.product_name,
                "brand": p.brand,
                "category": p.category,
                "is_blurry": bool(p.is_blurry),
                "box": None if p.box is None else [float(v) for v in p.box],
                "depth_m": None if p.depth_m is None else float(p.depth_m),
            }
            for p in annotation.products
        ]
        return {"products": products, "suitable_for_localization": bool(annotation.suitable_for_localization)}
    raise AnnotationError(f"not an annotation: {type(annotation).__name__}")
