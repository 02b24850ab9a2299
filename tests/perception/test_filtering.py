"""Trust filters: each switch on its own, with the paper's defaults."""

from __future__ import annotations

from vlmgloc.config import PerceptionConfig, preset
from vlmgloc.perception import GroceryAnnotation, GroceryProduct, LabAnnotation, LabObject, filter_annotation

LAB = LabAnnotation(
    (
        LabObject((0, 0, 10, 10), "wooden door", "S", 0.9),
        LabObject((0, 0, 10, 10), "blurry shadow", "QS", 0.29),
        LabObject((0, 0, 10, 10), "threshold chair", "QS", 0.3),
        LabObject((0, 0, 10, 10), "walking person", "D", 0.95),
        LabObject((0, 0, 10, 10), "faint person", "D", 0.1),
    )
)
GROCERY = GroceryAnnotation(
    (
        GroceryProduct("C0", "MDH Chana Masala", "MDH", "Spices", False),
        GroceryProduct("C1", "blurred packet", None, "Snacks", True),
    ),
    suitable_for_localization=True,
)


def _labels(annotation: LabAnnotation) -> list[str]:
    return [o.label for o in annotation.objects]


def test_paper_defaults_drop_low_confidence_and_dynamic() -> None:
    cfg = preset("lab").perception
    assert cfg.min_confidence == 0.3 and cfg.drop_dynamic and cfg.drop_blurry
    assert _labels(filter_annotation(LAB, cfg)) == ["wooden door", "threshold chair"]


def test_confidence_switch() -> None:
    cfg = PerceptionConfig(min_confidence=0.0)
    assert _labels(filter_annotation(LAB, cfg)) == ["wooden door", "blurry shadow", "threshold chair"]


def test_dynamic_switch() -> None:
    cfg = PerceptionConfig(drop_dynamic=False)
    assert _labels(filter_annotation(LAB, cfg)) == ["wooden door", "threshold chair", "walking person"]


def test_both_switches_off_keep_everything() -> None:
    cfg = PerceptionConfig(min_confidence=0.0, drop_dynamic=False)
    assert filter_annotation(LAB, cfg) == LAB


def test_blurry_switch_and_grocery_ignores_confidence() -> None:
    kept = filter_annotation(GROCERY, PerceptionConfig(min_confidence=1.0))
    assert [p.id for p in kept.products] == ["C0"]
    assert kept.suitable_for_localization is True
    retained = filter_annotation(GROCERY, PerceptionConfig(drop_blurry=False))
    assert retained == GROCERY


def test_blur_switch_does_not_touch_lab_and_lab_switches_do_not_touch_grocery() -> None:
    assert filter_annotation(LAB, PerceptionConfig(drop_blurry=False)) == filter_annotation(LAB, PerceptionConfig())
    assert filter_annotation(GROCERY, PerceptionConfig(drop_dynamic=False)) == filter_annotation(
        GROCERY, PerceptionConfig()
    )


def test_lab_objects_tagged_blurry_follow_the_blur_switch() -> None:
    annotation = LabAnnotation(
        (
            LabObject((0, 0, 10, 10), "smeared poster", "QS", 0.9, is_blurry=True),
            LabObject((0, 0, 10, 10), "wooden door", "S", 0.9),
        )
    )
    assert _labels(filter_annotation(annotation, PerceptionConfig())) == ["wooden door"]
    assert filter_annotation(annotation, PerceptionConfig(drop_blurry=False)) == annotation
