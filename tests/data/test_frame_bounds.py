"""A runaway VLM answer in frames.jsonl costs bounded memory: a line over MAX_FRAME_LINE_CHARS is skipped with its
length (read in pieces, never whole), and an answer with thousands of objects is capped where it is read."""

from __future__ import annotations

import json
import logging

import numpy as np

from tests.fixtures.datasets import frame, make_dataset
from vlmgloc.config import preset
from vlmgloc.data import dataset as dataset_module
from vlmgloc.data import validate_dataset
from vlmgloc.semantic.detections import detections_from_frames


def objects(n: int) -> dict:
    return {
        "objects": [
            {"box": [100, 200, 300, 400], "label": f"chair {i}", "perm": "QS", "conf": 0.9, "depth_m": 2.0}
            for i in range(n)
        ]
    }


def test_a_line_longer_than_the_bound_is_skipped_with_its_length_and_the_others_are_read(tmp_path, monkeypatch):
    monkeypatch.setattr(dataset_module, "MAX_FRAME_LINE_CHARS", 50_000)
    frames = [frame(0.0), frame(0.2, annotation=objects(2000)), frame(0.4), frame(0.6)]
    data = make_dataset(tmp_path / "ds", {"mapping": frames})
    path = data.sequence("mapping").frames_path
    long_line = path.read_text().splitlines()[1]
    assert len(long_line) > 50_000
    checked = list(data.sequence("mapping").iter_checked())
    assert [(line, f is not None) for line, f, _ in checked] == [(1, True), (2, False), (3, True), (4, True)]
    assert checked[1][2] == f"line is {len(long_line) + 1:,} characters long, more than the 50,000 a frame may have"
    report = validate_dataset(tmp_path / "ds")
    assert not report.ok and any("characters long" in str(p) for p in report.problems)


def test_a_line_exactly_at_the_bound_is_read(tmp_path, monkeypatch):
    data = make_dataset(tmp_path / "ds", {"mapping": [frame(0.0), frame(0.2)]})
    first = data.sequence("mapping").frames_path.read_text().splitlines()[0]
    monkeypatch.setattr(dataset_module, "MAX_FRAME_LINE_CHARS", len(first) + 1)  # the line and its newline
    assert all(f is not None for _, f, _ in data.sequence("mapping").iter_checked())
    monkeypatch.setattr(dataset_module, "MAX_FRAME_LINE_CHARS", len(first) - 1)
    assert all(f is None for _, f, _ in data.sequence("mapping").iter_checked())


def test_an_answer_with_thousands_of_objects_is_capped_when_the_map_is_built(tmp_path, caplog):
    data = make_dataset(tmp_path / "ds", {"mapping": [frame(0.0, annotation=objects(5000)), frame(0.2)]})
    config = preset("lab")
    caplog.set_level(logging.WARNING)
    frames = data.sequence("mapping").load()
    capped = detections_from_frames(frames, data.camera, "lab", config.perception)
    assert len(capped) == config.perception.max_objects_per_answer + 1
    assert "kept the first 200 of 5000 objects" in caplog.text
    config.perception.max_objects_per_answer = 1000
    assert len(detections_from_frames(frames, data.camera, "lab", config.perception)) == 1001
    assert json.loads(data.sequence("mapping").frames_path.read_text().splitlines()[0])["annotation"]["objects"][4999]
    assert np.isfinite(capped.xy).all()
