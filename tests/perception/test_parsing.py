"""The parser on a corpus of realistic broken VLM answers, plus invariants of truncation and garbage."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vlmgloc.errors import AnnotationError
from vlmgloc.perception import annotation_to_dict, parse_vlm_text
from vlmgloc.perception.parsing import CutDict, CutList, extract_json, loads_lenient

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


def test_lenient_reader_marks_cut_containers() -> None:
    value, complete, _ = loads_lenient('{"a": [1, 2, {"b": "x"}], "c": [3, {"d": ')
    assert not complete
    assert isinstance(value, CutDict) and value["a"] == [1, 2, {"b": "x"}]
    assert isinstance(value["c"], CutList) and value["c"][0] == 3 and isinstance(value["c"][1], CutDict)
    assert value["c"][1] == {}


def test_lenient_reader_literals_and_quotes() -> None:
    value, complete, repairs = loads_lenient("{'a': True, b: None, 'c': NaN, \"d\": 'it''s'}")
    assert complete
    assert value["a"] is True and value["b"] is None and math.isnan(value["c"])
    assert "quoted bare keys" in repairs and "converted non-JSON literals" in repairs


def test_extract_prefers_fenced_objects_over_prose_brackets() -> None:
    text = 'Codes: [S], [QS].\n```json\n[{"label": "door"}]\n```\nAlso [D].'
    found = extract_json(text)
    assert found.found and found.value == [{"label": "door"}]


def test_extract_falls_back_to_an_empty_array() -> None:
    found = extract_json("No objects were detected: []")
    assert found.found and found.value == []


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
