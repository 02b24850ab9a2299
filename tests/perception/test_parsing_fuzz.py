"""Property-based fuzzing (hypothesis): the answer parser never raises, whatever the text."""

from __future__ import annotations

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fixtures.fuzz import fragments, json_values
from vlmgloc.perception.annotations import annotation_to_dict
from vlmgloc.perception.lenient_json import extract_json
from vlmgloc.perception.parsing import annotation_from_dict, parse_vlm_text

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

lab_keys = st.sampled_from(
    [
        "box",
        "label",
        "perm",
        "conf",
        "depth_m",
        "is_blurry",
        "objects",
        "products",
        "id",
        "product_name",
        "brand",
        "category",
        "suitable_for_localization",
        "box_2d",
    ]
)
answer_items = st.dictionaries(lab_keys, json_values, max_size=8)
answers = st.one_of(
    st.lists(answer_items, max_size=4),
    st.builds(lambda items: {"objects": items}, st.lists(answer_items, max_size=4)),
    st.builds(
        lambda items, s: {"products": items, "suitable_for_localization": s},
        st.lists(answer_items, max_size=4),
        json_values,
    ),
    json_values,
)


def render(value) -> str:
    text = json.dumps(value, allow_nan=True, default=str)
    return text


@SETTINGS
@given(answers, st.sampled_from(["lab", "grocery"]))
def test_parsing_any_json_answer_raises_nothing_and_round_trips(value, domain):
    try:
        text = render(value)
    except ValueError:  # an integer too long for json.dumps: not something a server can send
        return
    result = parse_vlm_text(text, domain)
    assert result.kept == len(getattr(result.annotation, "objects", getattr(result.annotation, "products", ())))
    again = annotation_from_dict(annotation_to_dict(result.annotation), domain)
    assert again == result.annotation
    for item in annotation_to_dict(result.annotation).get("objects", []):
        assert 0.0 <= item["conf"] <= 1.0 and all(math.isfinite(v) for v in item.get("box", []))
        assert not any(ord(c) < 32 or c == "\x7f" for c in item["label"])


@SETTINGS
@given(st.lists(st.one_of(fragments, st.text(max_size=8)), max_size=40), st.sampled_from(["lab", "grocery"]))
def test_parsing_any_garbage_text_raises_nothing(pieces, domain):
    text = "".join(pieces)
    extract_json(text)
    parse_vlm_text(text, domain)


@SETTINGS
@given(answers, st.sampled_from(["lab", "grocery"]))
def test_reading_any_dataset_annotation_raises_nothing(value, domain):
    annotation_from_dict(value if isinstance(value, dict) else {"objects": value}, domain)
