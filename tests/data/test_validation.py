"""Validating a dataset: the summary of a good one, every bad frame reported with its line, missing files."""

from __future__ import annotations

import json

import pytest

from tests.fixtures.datasets import frame, make_dataset, write_lines
from vlmgloc.data import validate_dataset
from vlmgloc.errors import DatasetError


def test_validate_good_dataset_summary(tmp_path):
    make_dataset(tmp_path / "ds")
    report = validate_dataset(tmp_path / "ds")
    assert report.ok, report.problems
    mapping = report.sequences[0]
    assert (mapping.frames, mapping.scan_beams, mapping.annotated, mapping.with_gt) == (5, 5, 5, 5)
    assert mapping.duration_s == pytest.approx(0.8)


def test_bad_frames_are_reported_with_lines_and_skipped_when_streaming(tmp_path, caplog):
    ds = make_dataset(tmp_path / "ds")
    good = [json.dumps(frame(t)) for t in (0.0, 0.1)]
    lines = [
        good[0],
        "{not json",  # 2 malformed JSON
        json.dumps(frame(0.1, odom=[1.0, float("nan"), 0.0])).replace("NaN", "NaN"),  # 3 NaN pose
        good[1],  # 4 ok
        json.dumps(frame(0.1)),  # 5 duplicate t
        json.dumps(frame(0.05)),  # 6 out of order
        json.dumps(frame(0.3, scan={"angle_min": 0, "angle_increment": 0.1, "range_max": 5, "ranges": [1, 2]})),  # 7
        json.dumps(frame(0.4, image="../../../../etc/passwd")),  # 8 leaves dataset
        json.dumps(frame(0.5, odom=[1, 2])),  # 9 short pose
        json.dumps([1, 2, 3]),  # 10 not an object
        json.dumps(
            frame(
                0.6,
                scan={"angle_min": 0, "angle_increment": 0.1, "angle_max": 0.5, "range_max": 5, "ranges": [1, 2, 3]},
            )
        ),  # 11 count vs angle_max
        json.dumps(frame(0.7)),  # 12 ok
    ]
    path = tmp_path / "ds/sequences/test_00/frames.jsonl"
    write_lines(path, lines)
    report = validate_dataset(tmp_path / "ds")
    bad_lines = sorted(p.line for p in report.problems)
    assert bad_lines == [2, 3, 5, 6, 7, 8, 9, 10, 11]
    messages = {p.line: p.message for p in report.problems}
    assert "malformed JSON" in messages[2]
    assert "NaN" in messages[3]
    assert "duplicate" in messages[5] and "out-of-order" in messages[6]
    assert "ranges" in messages[7] and "leaves the dataset" in messages[8]
    assert all(str(p.path).endswith("test_00/frames.jsonl") for p in report.problems)
    frames = list(ds.sequence("test_00").frames())
    assert [f.t for f in frames] == [0.0, 0.1, 0.7]
    assert "frames.jsonl:2" in caplog.text


def test_missing_sequence_and_map(tmp_path):
    ds = make_dataset(tmp_path / "ds")
    with pytest.raises(DatasetError, match="no sequence 'nope'"):
        ds.sequence("nope")
    (tmp_path / "ds/map.pgm").unlink()
    (tmp_path / "ds/sequences/test_00/frames.jsonl").unlink()
    report = validate_dataset(tmp_path / "ds")
    text = "\n".join(str(p) for p in report.problems)
    assert "map image" in text and "has no frames.jsonl" in text
