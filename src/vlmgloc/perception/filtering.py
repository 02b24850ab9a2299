"""Which VLM detections are trusted (the paper's Section 4.1 filters), each switchable for ablations.

- lab: detections with ``conf < min_confidence`` (0.3) are dropped, and ``[Dynamic]`` ones (people),
  and those the VLM tagged ``[Blurry]`` (the paper: "[Dynamic] [Blurry] objects are filtered");
- grocery: ``is_blurry`` crops are dropped (off = the paper's "retained blurry crops" ablation);
  grocery products carry no confidence, so ``min_confidence`` does not apply to them.

The same function serves map building and live queries, so both see the same items.
"""

from __future__ import annotations

from vlmgloc.config import PerceptionConfig
from vlmgloc.errors import AnnotationError
from vlmgloc.perception.annotations import Annotation, GroceryAnnotation, LabAnnotation, LabObject

__all__ = ["filter_annotation", "keep_lab_object"]


def keep_lab_object(obj: LabObject, cfg: PerceptionConfig) -> bool:
    """True if a lab detection passes the confidence, blur and permanence filters."""
    if obj.conf < cfg.min_confidence:
        return False
    if cfg.drop_blurry and obj.is_blurry:
        return False
    return not (cfg.drop_dynamic and obj.perm == "D")


def filter_annotation(annotation: Annotation, cfg: PerceptionConfig) -> Annotation:
    """The annotation with untrusted items removed (see the module docstring for the rules)."""
    if isinstance(annotation, LabAnnotation):
        return LabAnnotation(tuple(obj for obj in annotation.objects if keep_lab_object(obj, cfg)))
    if isinstance(annotation, GroceryAnnotation):
        products = tuple(p for p in annotation.products if not (cfg.drop_blurry and p.is_blurry))
        return GroceryAnnotation(products, suitable_for_localization=annotation.suitable_for_localization)
    raise AnnotationError(f"not an annotation: {type(annotation).__name__}")
