"""Scene strings: format, determinism, ordering, item cap, and the one-call helper."""

from __future__ import annotations

import itertools
import math

import pytest

from vlmgloc.config import PerceptionConfig, preset
from vlmgloc.data import CameraModel
from vlmgloc.perception import (
    GroceryAnnotation,
    GroceryProduct,
    LabAnnotation,
    LabObject,
    SceneItem,
    annotation_from_dict,
    normalize_item_text,
    parse_scene_string,
    parse_vlm_text,
    scene_items,
    scene_string,
    scene_string_from_annotation,
)

CAMERA = CameraModel(hfov_deg=90.0, width=1000, height=500)
LAB = LabAnnotation(
    (
        LabObject(
            (0, 600, 500, 1000),
            "yellow metal  JUSTRITE flammables storage cabinet with warning labels.",
            "QS",
            0.9,
            3.0,
        ),
        LabObject((0, 0, 500, 200), "light-brown wooden door with metal kick plate", "S", 0.8, 5.0),
        LabObject((0, 400, 500, 600), "Black mesh office chair", "QS", 0.7, 1.5),
        LabObject((0, 400, 500, 600), "person walking", "D", 0.9, 2.0),
    )
)


def test_lab_scene_string_paper_format() -> None:
    text = scene_string_from_annotation(LAB, preset("lab").perception)
    assert text == (
        "[Quasi-Static] Black mesh office chair; "
        "[Static] light-brown wooden door with metal kick plate; "
        "[Quasi-Static] yellow metal JUSTRITE flammables storage cabinet with warning labels"
    )


def test_tags_off_is_the_same_items_untagged() -> None:
    cfg = PerceptionConfig(include_perm_tags=False)
    assert scene_string_from_annotation(LAB, cfg) == (
        "Black mesh office chair; light-brown wooden door with metal kick plate; "
        "yellow metal JUSTRITE flammables storage cabinet with warning labels"
    )


def test_dynamic_items_carry_their_tag_when_kept() -> None:
    text = scene_string_from_annotation(LAB, PerceptionConfig(drop_dynamic=False))
    assert "[Dynamic] person walking" in text


def test_order_is_independent_of_annotation_order() -> None:
    cfg = preset("lab").perception
    strings = {scene_string_from_annotation(LabAnnotation(perm), cfg) for perm in itertools.permutations(LAB.objects)}
    assert len(strings) == 1


def test_items_carry_their_bearing_from_the_camera_model() -> None:
    items = scene_items(LAB, PerceptionConfig(), CAMERA)
    bearings = {item.text: item.bearing for item in items}
    assert bearings["light-brown wooden door with metal kick plate"] == pytest.approx(math.atan(400 / 500))
    assert bearings["Black mesh office chair"] == pytest.approx(0.0)


def test_items_without_camera_have_no_bearing() -> None:
    items = scene_items(LAB, PerceptionConfig())
    assert all(item.bearing is None for item in items)
    mixed = [SceneItem("b", "S", None, None), SceneItem("a", "S", None, None), SceneItem("z", "S", None, 0.2)]
    assert scene_string(mixed, include_perm_tags=False) == "a; b; z"


def test_max_items_keeps_the_nearest() -> None:
    items = [
        SceneItem("far", "S", depth=9.0),
        SceneItem("unknown", "S"),
        SceneItem("near", "S", depth=1.0),
        SceneItem("middle", "S", depth=4.0),
    ]
    assert scene_string(items, include_perm_tags=False, max_items=2) == "middle; near"
    assert scene_string(items, include_perm_tags=False, max_items=3) == "far; middle; near"
    assert scene_string(items, include_perm_tags=False, max_items=10) == "far; middle; near; unknown"


def test_grocery_items_are_name_brand_category() -> None:
    annotation = GroceryAnnotation(
        (
            GroceryProduct("C0", "MDH Pav Bhaji Masala", "MDH", "Spices", False),
            GroceryProduct("C1", "Swad Yellow Vatana (Peas)", "Swad", "Lentils", False),
            GroceryProduct("C2", "Loose  tea packet.", None, None, False),
            GroceryProduct("C3", "Blurry thing", None, "Snacks", True),
        )
    )
    cfg = preset("grocery").perception
    assert scene_string_from_annotation(annotation, cfg) == (
        "Loose tea packet; MDH Pav Bhaji Masala, MDH, Spices; Swad Yellow Vatana (Peas), Swad, Lentils"
    )
    items = scene_items(annotation, cfg)
    assert [item.cls for item in items] == ["Spices", "Lentils", "Tea", "Snacks"]
    assert all(item.perm is None for item in items)
    names_only = PerceptionConfig(include_brand_category=False, drop_blurry=False)
    assert scene_string_from_annotation(annotation, names_only) == (
        "Blurry thing; Loose tea packet; MDH Pav Bhaji Masala; Swad Yellow Vatana (Peas)"
    )


def test_empty_scene_is_empty_string() -> None:
    cfg = preset("lab").perception
    assert scene_string([]) == ""
    assert scene_string_from_annotation(LabAnnotation(()), cfg) == ""
    only_dynamic = LabAnnotation((LabObject(None, "person", "D", 0.9),))
    assert scene_string_from_annotation(only_dynamic, cfg) == ""
    assert scene_string_from_annotation(annotation_from_dict(None, "grocery"), preset("grocery").perception) == ""


@pytest.mark.parametrize(
    ("raw", "clean"),
    [
        ("  door  with\n glass. ", "door with glass"),
        ("chair;", "chair"),
        ("a; b", "a, b"),
        ("- sign:", "sign"),
        ("Swad Yellow Vatana (Peas).", "Swad Yellow Vatana (Peas)"),
        ("CASE Kept", "CASE Kept"),
        ("...", ""),
    ],
)
def test_item_text_normalization(raw: str, clean: str) -> None:
    assert normalize_item_text(raw) == clean


def test_map_and_query_strings_agree_for_the_same_scene() -> None:
    cfg = preset("lab").perception
    as_dict = {
        "objects": [
            {"box": [0, 600, 500, 1000], "label": o.label, "perm": o.perm, "conf": o.conf}
            for o in reversed(LAB.objects)
        ]
    }
    spelled = {"S": "[Static]", "QS": "Quasi-Static", "D": "dynamic"}
    entries = [
        f"{{'box': '0,600,500,1000', 'label': '{o.label}', 'perm': '{spelled[o.perm]}', 'conf': '{o.conf * 100:.0f}%'}}"
        for o in LAB.objects
    ]
    from_text = parse_vlm_text("```json\n[" + ", ".join(entries) + ",]\n```", "lab")
    assert from_text.kept == 4, from_text.problems
    expected = scene_string_from_annotation(LAB, cfg)
    assert scene_string_from_annotation(annotation_from_dict(as_dict, "lab"), cfg) == expected
    assert scene_string_from_annotation(from_text.annotation, cfg) == expected


def test_hand_built_items_are_normalized_like_parsed_ones() -> None:
    raw = [SceneItem(" door  with glass. ", "S"), SceneItem("   ", "QS"), SceneItem("chair;", "QS")]
    clean = [SceneItem("door with glass", "S"), SceneItem("chair", "QS")]
    assert scene_string(raw) == scene_string(clean) == "[Quasi-Static] chair; [Static] door with glass"


def test_item_range_comes_from_z_depth_and_bearing():
    """depth_m is z-depth along the optical axis; an item at the view's edge is farther (regression)."""
    import math

    from vlmgloc.data import CameraModel
    from vlmgloc.perception.scene import range_of_depth

    cam = CameraModel(hfov_deg=90.0, width=1000, height=500)
    ann = annotation_from_dict(
        {
            "objects": [
                {"box": [0, 0, 100, 2], "label": "door at the left edge", "perm": "S", "conf": 0.9, "depth_m": 3.0},
                {"box": [0, 499, 100, 501], "label": "sign in the centre", "perm": "S", "conf": 0.9, "depth_m": 3.0},
            ]
        },
        "lab",
    )
    edge, centre = scene_items(ann, PerceptionConfig(), cam)
    assert edge.bearing == pytest.approx(math.pi / 4, abs=1e-2)
    assert edge.depth == pytest.approx(3.0 / math.cos(edge.bearing))
    assert centre.depth == pytest.approx(3.0)
    assert range_of_depth(None, 0.3) is None and range_of_depth(2.0, None) == 2.0


def test_parse_scene_string_reads_back_what_scene_string_wrote():
    items = [
        SceneItem("light-brown wooden door", "S"),
        SceneItem("black mesh office chair", "QS"),
        SceneItem("person in a red jacket", "D"),
    ]
    text = scene_string(items)
    assert sorted((i.text, i.perm) for i in parse_scene_string(text)) == sorted((i.text, i.perm) for i in items)
    assert parse_scene_string("") == []
    untagged = parse_scene_string("red banner; grey cabinet")
    assert [(i.text, i.perm) for i in untagged] == [("red banner", None), ("grey cabinet", None)]


def test_normalize_item_text_of_non_strings_and_repeats():
    from vlmgloc.perception.scene import normalize_item_text

    assert normalize_item_text(12) == "12" and normalize_item_text(12.5) == "12.5"
    assert [normalize_item_text(" - red  chair; left. ") for _ in range(2)] == ["red chair, left"] * 2
