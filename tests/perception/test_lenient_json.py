"""The lenient JSON reader: cut containers, non-JSON literals, where the JSON is found in prose."""

from __future__ import annotations

import math

from vlmgloc.perception.lenient_json import CutDict, CutList, extract_json, loads_lenient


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
