"""Writing ``frames.jsonl``: numpy values become JSON numbers, NaN and infinity become null."""

from __future__ import annotations

import json

import numpy as np


def test_write_frames_cleans_numpy_and_nan(tmp_path):
    from vlmgloc.data import write_frames

    path = tmp_path / "f.jsonl"
    write_frames(
        path,
        [
            {"t": np.float64(0.5), "odom": np.array([1.0, 2.0, 0.0]), "x": [float("inf"), 1]},
            {"t": 1.0, "odom": [0, 0, 0]},
        ],
    )
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert lines == [{"t": 0.5, "odom": [1.0, 2.0, 0.0], "x": [None, 1]}, {"t": 1.0, "odom": [0, 0, 0]}]
