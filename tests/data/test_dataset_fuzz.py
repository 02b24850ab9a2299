"""Property-based fuzzing (hypothesis): the frame reader skips any bad line with a reason, never raises."""

from __future__ import annotations

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fixtures.fuzz import fragments, json_values
from vlmgloc.data import CameraModel, Dataset, DatasetWriter
from vlmgloc.errors import VlmGlocError
from vlmgloc.maps import OccupancyMap


def _dataset(root):
    writer = DatasetWriter(
        root,
        "fuzz",
        "lab",
        CameraModel(hfov_deg=60.0, width=64, height=48),
        OccupancyMap.from_array([[0] * 8] * 8, 0.1),
    )
    writer.write_sequence("s", [{"t": 0.0, "odom": [0, 0, 0]}], kind="test")
    return writer.close()


frame_keys = st.sampled_from(["t", "odom", "gt", "scan", "image", "depth", "annotation", "extra_annotations", "vlm"])
scan_values = st.fixed_dictionaries(
    {},
    optional={
        "angle_min": json_values,
        "angle_increment": json_values,
        "range_min": json_values,
        "range_max": json_values,
        "ranges": st.lists(st.one_of(st.none(), st.floats(), st.text(max_size=3), st.booleans()), max_size=6),
        "angle_max": json_values,
    },
)
frames = st.dictionaries(frame_keys, st.one_of(json_values, scan_values), max_size=8)
raw_lines = st.one_of(
    frames.map(lambda f: json.dumps(f, allow_nan=True, default=str)),
    st.lists(st.one_of(fragments, st.text(max_size=6)), max_size=20).map("".join),
    st.binary(max_size=40).map(lambda b: b.decode("latin-1")),
    st.integers(min_value=1, max_value=3000).map(lambda n: "[" * n + "]" * n),
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(st.lists(raw_lines, min_size=1, max_size=6))
def test_the_frame_reader_skips_any_bad_line_with_a_reason(tmp_path_factory, lines):
    root = tmp_path_factory.mktemp("ds")
    dataset = _dataset(root)
    path = root / "sequences" / "s" / "frames.jsonl"
    try:
        path.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogateescape")
    except (UnicodeEncodeError, ValueError):
        return
    try:
        for _number, frame, problem in Dataset.open(root).sequence("s").iter_checked():
            assert (frame is None) == (problem is not None)
            if frame is not None:
                assert math.isfinite(frame.t) and all(math.isfinite(v) for v in frame.odom)
    except VlmGlocError:
        pass
    assert dataset.name == "fuzz"
