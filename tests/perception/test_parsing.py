"""The annotation parser on a corpus of realistic broken VLM answers, plus invariants of truncation,
garbage, dataset dicts and permanence spellings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vlmgloc.errors import AnnotationError
from vlmgloc.perception import (
    GroceryAnnotation,
    LabAnnotation,
    LabObject,
    annotation_from_dict,
    annotation_to_dict,
    empty_annotation,
    normalize_perm,
    parse_annotation_data,
    parse_vlm_text,
)
from vlmgloc.perception.parsing import _clean_text

CORPUS = Path(__file__).parent / "corpus"


EXPECTED = {k: v for k, v in json.loads((CORPUS / "expected.json").read_text()).items() if not k.startswith("_")}


def test_every_corpus_file_has_expectations() -> None:
    files = {p.stem for p in CORPUS.glob("*.txt")}
    assert files == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_corpus_answer(name: str) -> None:
    expected = EXPECTED[name]
    result = parse_vlm_text((CORPUS / f"{name}.txt").read_text(), expected["domain"])
    assert (result.kept, result.dropped) == (expected["kept"], expected["dropped"]), result.problems
    assert result.truncated is expected["truncated"]
    assert len(result.problems) == expected["problems"], result.problems
    for repair in expected.get("repairs_include", []):
        assert repair in result.repairs
    annotation = result.annotation
    if expected["domain"] == "lab":
        objects = annotation.objects
        assert len(objects) == expected["kept"]
        if "perms" in expected:
            assert [o.perm for o in objects] == expected["perms"]
        if "labels" in expected:
            assert [o.label for o in objects] == expected["labels"]
        if "boxes" in expected:
            assert [list(o.box) for o in objects] == expected["boxes"]
        if "confs" in expected:
            assert [o.conf for o in objects] == pytest.approx(expected["confs"])
        if "depths" in expected:
            assert [o.depth_m for o in objects] == expected["depths"]
        if "blurry" in expected:
            assert [o.is_blurry for o in objects] == expected["blurry"]
    else:
        products = annotation.products
        assert len(products) == expected["kept"]
        assert annotation.suitable_for_localization is expected["suitable"]
        for field, key in (("product_name", "names"), ("brand", "brands"), ("is_blurry", "blurry"), ("id", "ids")):
            if key in expected:
                assert [getattr(p, field) for p in products] == expected[key]


def test_problems_name_the_reason() -> None:
    result = parse_vlm_text((CORPUS / "lab_bad_values.txt").read_text(), "lab")
    text = "\n".join(result.problems)
    for reason in (
        "outside the 0-1000 range",
        "y1 <= y2",
        "NaN",
        "no label",
        "'high' is not a number",
        "outside 0..1",
        "not an object (str)",
        "not an object (int)",
        "depth_m",
    ):
        assert reason in text


def test_strict_raises_only_when_asked() -> None:
    text = (CORPUS / "lab_truncated_mid_object.txt").read_text()
    assert parse_vlm_text(text, "lab").kept == 2
    with pytest.raises(AnnotationError, match="frames.jsonl:7: annotation rejected"):
        parse_vlm_text(text, "lab", strict=True, path="frames.jsonl", line=7)
    clean = (CORPUS / "lab_clean_array.txt").read_text()
    assert parse_vlm_text(clean, "lab", strict=True).kept == 3


def test_unknown_domain_is_an_error() -> None:
    with pytest.raises(AnnotationError, match="unknown annotation domain"):
        parse_vlm_text("[]", "kitchen")


def test_strict_json_answer_needs_no_repairs() -> None:
    result = parse_vlm_text((CORPUS / "lab_clean_array.txt").read_text(), "lab")
    assert result.repairs == [] and result.clean


def test_absurdly_deep_nesting_is_a_problem_not_a_crash() -> None:
    for text in ("[" * 5000, "[" * 5000 + "]" * 5000, '{"objects": ' + "[" * 5000):
        result = parse_vlm_text(text, "lab")
        assert result.kept == 0 and result.problems


def _full_lab_answer() -> tuple[str, list[dict]]:
    objects = [
        {
            "box": [10 * i, 20, 10 * i + 50, 400],
            "label": f"grey storage cabinet number {i}",
            "perm": "QS",
            "conf": 0.5 + 0.01 * i,
            "depth_m": 1.0 + i,
        }
        for i in range(6)
    ]
    return json.dumps(objects, indent=1), objects


def test_every_truncation_keeps_exactly_the_completed_prefix() -> None:
    text, objects = _full_lab_answer()
    full = annotation_to_dict(parse_vlm_text(text, "lab").annotation)["objects"]
    assert len(full) == len(objects)
    for cut in range(1, len(text)):
        result = parse_vlm_text(text[:cut], "lab")
        kept = annotation_to_dict(result.annotation)["objects"]
        assert kept == full[: len(kept)], cut
        complete_items = text[:cut].count("}")
        assert len(kept) == complete_items, cut
        assert result.kept + result.dropped <= len(objects)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from(list("[]{}\"',:0123456789.-eE truefalsnNIyQSD\n%`#/*\\")), max_size=80))
def test_garbage_never_raises(text: str) -> None:
    for domain in ("lab", "grocery"):
        result = parse_vlm_text(text, domain)
        assert result.kept >= 0 and result.dropped >= 0
        assert result.kept == len(getattr(result.annotation, "objects" if domain == "lab" else "products"))


@settings(max_examples=100, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.floats(allow_nan=True) | st.text(max_size=8) | st.integers(),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
        max_leaves=12,
    )
)
def test_any_json_value_never_raises(value: object) -> None:
    text = json.dumps(value)
    for domain in ("lab", "grocery"):
        parse_vlm_text(text, domain)


def test_grocery_truncation_keeps_the_completed_products_and_a_consistent_flag() -> None:
    products = [
        {
            "id": f"C{i}",
            "product_name": f"Laxmi Moong Dal {i} kg",
            "brand": "Laxmi",
            "category": "Lentils",
            "is_blurry": i % 2 == 1,
        }
        for i in range(4)
    ]
    text = json.dumps({"products": products, "suitable_for_localization": False})
    full = parse_vlm_text(text, "grocery").annotation
    assert len(full.products) == 4 and full.suitable_for_localization is False
    flag_at = text.index('"suitable_for_localization"')
    for cut in range(1, len(text)):
        annotation = parse_vlm_text(text[:cut], "grocery").annotation
        assert annotation.products == full.products[: len(annotation.products)], cut
        if cut < flag_at:
            assert annotation.suitable_for_localization is bool(annotation.products), cut
    assert parse_vlm_text(text[:-1], "grocery").annotation == full


def test_from_dict_is_lenient_like_the_text_parser() -> None:
    data = {
        "objects": [
            {"box": "10,20,30,40", "label": " chair ", "perm": "Quasi-Static", "conf": "90%"},
            {"label": "", "perm": "S", "conf": 0.9},
        ]
    }
    result = parse_annotation_data(data, "lab")
    assert (result.kept, result.dropped) == (1, 1)
    assert result.annotation.objects[0] == LabObject((10.0, 20.0, 30.0, 40.0), "chair", "QS", 0.9)
    assert annotation_from_dict(data, "lab") == result.annotation


def test_from_dict_strict_names_the_file_and_line() -> None:
    with pytest.raises(AnnotationError, match=r"seq/frames.jsonl:3: .*no label"):
        annotation_from_dict(
            {"objects": [{"perm": "S", "conf": 0.9}]}, "lab", strict=True, path="seq/frames.jsonl", line=3
        )


def test_none_is_an_empty_annotation() -> None:
    assert annotation_from_dict(None, "lab") == LabAnnotation(())
    assert annotation_from_dict(None, "grocery") == GroceryAnnotation((), suitable_for_localization=False)
    assert empty_annotation("grocery").suitable_for_localization is False


@pytest.mark.parametrize(
    ("spelling", "code"),
    [
        ("S", "S"),
        ("s", "S"),
        ("Static", "S"),
        ("[Static]", "S"),
        ("[S]", "S"),
        ("structural", "S"),
        ("QS", "QS"),
        ("qs", "QS"),
        ("[QS]", "QS"),
        ("Quasi-Static", "QS"),
        ("quasi static", "QS"),
        ("quasi_static", "QS"),
        ("[Quasi-Static]", "QS"),
        ("Dynamic", "D"),
        ("D", "D"),
        ("[Dynamic]", "D"),
        ("S/QS/D", None),
        ("static-ish", None),
        ("", None),
        (None, None),
        (1, None),
    ],
)
def test_permanence_spellings(spelling: object, code: str | None) -> None:
    assert normalize_perm(spelling) == code


def test_clean_text_keeps_numbers_of_equal_hash_apart():
    """``_clean_text`` caches strings only: 1, 1.0 and True hash alike but read differently."""
    assert [_clean_text(v) for v in (1, 1.0, True, "1", " 1 ", "null", "  Aashirvaad\tAtta ")] == [
        "1",
        "1.0",
        None,
        "1",
        "1",
        None,
        "Aashirvaad Atta",
    ]
