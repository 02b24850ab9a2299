"""Typed annotations: contract dicts written and read back, immutability, blur flag."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vlmgloc.errors import AnnotationError
from vlmgloc.perception import (
    GroceryAnnotation,
    GroceryProduct,
    LabAnnotation,
    LabObject,
    annotation_from_dict,
    annotation_to_dict,
    parse_vlm_text,
)
from vlmgloc.perception.parsing import _NULL_WORDS

LAB_DICT = {
    "objects": [
        {
            "box": [120.0, 40.0, 880.0, 310.0],
            "label": "black mesh office chair",
            "perm": "QS",
            "conf": 0.92,
            "depth_m": 2.4,
        },
        {"box": [30.0, 500.0, 990.0, 760.0], "label": "light-brown wooden door", "perm": "S", "conf": 0.88},
    ]
}


GROCERY_DICT = {
    "products": [
        {
            "id": "C0",
            "product_name": "MDH Pav Bhaji Masala",
            "brand": "MDH",
            "category": "Spices",
            "is_blurry": False,
            "box": [100.0, 0.0, 300.0, 200.0],
            "depth_m": 1.2,
        },
        {
            "id": "C1",
            "product_name": "Jiva Organic Mustard Oil",
            "brand": None,
            "category": None,
            "is_blurry": True,
            "box": None,
            "depth_m": None,
        },
    ],
    "suitable_for_localization": True,
}


def test_lab_dict_round_trip() -> None:
    annotation = annotation_from_dict(LAB_DICT, "lab")
    assert isinstance(annotation, LabAnnotation)
    assert annotation.objects[0] == LabObject((120.0, 40.0, 880.0, 310.0), "black mesh office chair", "QS", 0.92, 2.4)
    assert annotation.objects[1].depth_m is None
    assert annotation_to_dict(annotation) == LAB_DICT


def test_grocery_dict_round_trip() -> None:
    annotation = annotation_from_dict(GROCERY_DICT, "grocery")
    assert isinstance(annotation, GroceryAnnotation)
    assert annotation.products[1] == GroceryProduct("C1", "Jiva Organic Mustard Oil", None, None, True)
    assert annotation_to_dict(annotation) == GROCERY_DICT


def test_text_round_trip_through_json() -> None:
    for data, domain in ((LAB_DICT, "lab"), (GROCERY_DICT, "grocery")):
        result = parse_vlm_text(json.dumps(data), domain)
        assert result.clean and annotation_to_dict(result.annotation) == data


def test_annotations_are_immutable_and_hashable() -> None:
    annotation = annotation_from_dict(LAB_DICT, "lab")
    with pytest.raises(AttributeError):
        annotation.objects[0].label = "x"  # type: ignore[misc]
    assert hash(annotation) == hash(annotation_from_dict(LAB_DICT, "lab"))


def test_to_dict_rejects_other_types() -> None:
    with pytest.raises(AnnotationError):
        annotation_to_dict({"objects": []})  # type: ignore[arg-type]


_coord = st.integers(0, 1000).map(float)


_box = st.tuples(_coord, _coord, _coord, _coord).map(
    lambda b: (min(b[0], b[2]), min(b[1], b[3]), max(b[0], b[2]), max(b[1], b[3]))
)


_text = st.text(
    alphabet=st.characters(codec="utf-8", exclude_categories=("Cc", "Cs", "Zs", "Zl", "Zp")), min_size=1, max_size=20
)


_label = _text.filter(
    lambda t: (
        t.lower() not in _NULL_WORDS
        and not t.startswith("[")
        and not t.lower().startswith(("static", "quasi", "dynamic"))
    )
)


_lab_object = st.builds(
    LabObject,
    st.none() | _box,
    _label,
    st.sampled_from(["S", "QS", "D"]),
    st.floats(0.0, 1.0),
    st.none() | st.floats(0.01, 50.0),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_lab_object, max_size=6))
def test_lab_round_trip_property(objects: list[LabObject]) -> None:
    annotation = LabAnnotation(tuple(objects))
    data = annotation_to_dict(annotation)
    result = parse_vlm_text(json.dumps(data), "lab")
    assert result.annotation == annotation, result.problems


def test_lab_blur_flag_is_written_only_when_set() -> None:
    annotation = LabAnnotation(
        (
            LabObject((0.0, 0.0, 1.0, 1.0), "smeared poster", "QS", 0.4, is_blurry=True),
            LabObject(None, "door", "S", 0.9),
        )
    )
    data = annotation_to_dict(annotation)
    assert data["objects"][0]["is_blurry"] is True and "is_blurry" not in data["objects"][1]
    assert "box" not in data["objects"][1]
    assert annotation_from_dict(data, "lab") == annotation
