"""Reading the dataset contract: round trips, streaming, bad dataset.yaml, extra keys, extrinsics, nesting."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from tests.fixtures.datasets import CAMERA, frame, make_dataset, small_map, write_lines
from vlmgloc.data import CameraModel, Dataset, DatasetWriter, Frame, validate_dataset
from vlmgloc.errors import DatasetError


def test_write_read_round_trip(tmp_path):
    ds = make_dataset(tmp_path / "ds")
    again = Dataset.open(tmp_path / "ds")
    assert again.name == "tiny" and again.domain == "lab"
    assert again.mapping_names == ["mapping"] and again.test_names == ["test_00"]
    np.testing.assert_array_equal(again.map.grid, ds.map.grid)
    frames = again.sequence("mapping").load()
    assert [f.t for f in frames] == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8])
    f = frames[1]
    assert f.odom == pytest.approx((1.1, 0.5, 0.1)) and f.gt == pytest.approx((1.2, 1.0, 0.0))
    r = f.scan.ranges_array()
    # null and NaN are no-returns; 8.0 == range_max is outside [range_min, range_max)
    assert r[0] == 1.0 and r[2] == 2.5 and np.isnan(r[[1, 3, 4]]).all()
    np.testing.assert_allclose(f.scan.angles(), [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert f.annotation["objects"][0]["label"] == "black mesh office chair"
    # NaN was written as null: every line is strict JSON
    for line in (tmp_path / "ds/sequences/mapping/frames.jsonl").read_text().splitlines():
        json.loads(line, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_camera_model_bearings():
    cam = CameraModel(**CAMERA)
    assert cam.fx == pytest.approx(320 / math.tan(math.radians(80.5 / 2)))
    # a box left of centre has a positive (counter-clockwise) bearing
    assert float(cam.bearing_of_box([0, 100, 100, 200])) > 0
    assert float(cam.bearing_of_box([0, 450, 100, 550])) == pytest.approx(0.0)
    # the image edge is half the field of view away
    assert float(cam.bearing_of_pixel(0.0)) == pytest.approx(math.radians(80.5 / 2))
    assert float(cam.pixel_of_bearing(cam.bearing_of_pixel(123.0))) == pytest.approx(123.0)


def test_bad_dataset_yaml(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        Dataset.open(tmp_path / "nothing")
    (tmp_path / "a").mkdir()
    with pytest.raises(DatasetError, match="no dataset.yaml"):
        Dataset.open(tmp_path / "a")
    make_dataset(tmp_path / "ds")
    meta = yaml.safe_load((tmp_path / "ds/dataset.yaml").read_text())
    meta["domain"] = "kitchen"
    (tmp_path / "ds/dataset.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(DatasetError, match="domain"):
        Dataset.open(tmp_path / "ds")
    report = validate_dataset(tmp_path / "ds")
    assert not report.ok and "dataset.yaml" in str(report.problems[0])


def test_extra_keys_are_kept(tmp_path):
    make_dataset(tmp_path / "ds", {"mapping": [frame(0.0, vendor_field={"a": 1})]})
    f = Dataset.open(tmp_path / "ds").sequence("mapping").load()[0]
    assert f.model_extra["vendor_field"] == {"a": 1}
    assert f.to_json_dict()["vendor_field"] == {"a": 1}


def test_frames_stream_lazily(tmp_path):
    make_dataset(tmp_path / "ds", {"mapping": [frame(i * 0.1) for i in range(1000)]})
    stream = Dataset.open(tmp_path / "ds").sequence("mapping").frames()
    first = next(stream)
    assert isinstance(first, Frame) and first.t == 0.0


def test_extrinsics_are_optional_and_give_scans_their_mount(tmp_path):
    ds = make_dataset(tmp_path / "plain")
    assert ds.info.extrinsics is None
    assert "extrinsics" not in yaml.safe_load((tmp_path / "plain" / "dataset.yaml").read_text())
    assert ds.sequence("mapping").load()[0].scan.mount is None
    root = tmp_path / "mounted"
    writer = DatasetWriter(
        root,
        "tiny",
        "lab",
        CAMERA,
        small_map(),
        extra={
            "extrinsics": {
                "base_frame": "base_link",
                "laser": {"x": 0.1, "yaw": 0.05},
                "camera": {"x": 0.03, "z": 0.25, "frame": "camera_optical_frame"},
            }
        },
    )
    own = frame(0.4)
    own["scan"] = dict(own["scan"], mount=[0.2, 0.0, 0.0])
    writer.write_sequence("mapping", [frame(0.0), frame(0.2), own], kind="mapping")
    ds = writer.close()
    assert validate_dataset(root).ok
    ext = ds.info.extrinsics
    assert (
        ext.laser.planar() == (0.1, 0.0, 0.05) and ext.camera.z == 0.25 and ext.camera.frame == "camera_optical_frame"
    )
    frames = ds.sequence("mapping").load()
    assert [f.scan.mount for f in frames] == [(0.1, 0.0, 0.05), (0.1, 0.0, 0.05), (0.2, 0.0, 0.0)]
    bad = yaml.safe_load((root / "dataset.yaml").read_text())
    bad["extrinsics"]["laser"]["x"] = float("nan")
    (root / "dataset.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(DatasetError, match="extrinsics.laser: x must be finite"):
        Dataset.open(root)


def _nested(depth: int, leaf: object = 1) -> object:
    """A value ``depth`` levels of alternating lists and objects deep around ``leaf``."""
    value = leaf
    for level in range(depth):
        value = [value] if level % 2 else {"k": value}
    return value


def _random_json(rng: np.random.Generator, depth: int = 0) -> object:
    """A random JSON value whose strings are full of brackets, quotes and backslashes."""
    kind = rng.integers(0, 4 if depth < 6 else 2)
    if kind == 0:
        return float(rng.normal())
    if kind == 1:
        return "".join(rng.choice(list('ab[]{}"\\ ,:'), size=int(rng.integers(0, 8))))
    children = [_random_json(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    return children if kind == 2 else {f"k{i}]{{": c for i, c in enumerate(children)}


def test_text_nesting_is_the_decoded_nesting():
    """The text-level depth (the reader's fast path) equals the walk's over decoded values, strings with
    brackets, quotes and escapes included, so skipping the walk when the text is shallow changes nothing."""
    from vlmgloc.data.dataset import _nesting_exceeds, _text_nesting

    rng = np.random.default_rng(3)
    for _ in range(300):
        value = _random_json(rng)
        depth = _text_nesting(json.dumps(value))
        wrapped = [value]  # the reader walks a list of the frame's values: the frame itself is level 1
        assert not _nesting_exceeds(wrapped, depth + 1)
        assert depth == 0 or _nesting_exceeds(wrapped, depth)
    assert _text_nesting(json.dumps({"a": "]]]]", "b": _nested(5)})) == 6


def test_deeply_nested_frames_are_skipped_even_behind_closing_brackets_in_strings(tmp_path, caplog):
    ds = make_dataset(tmp_path / "ds")
    deep = frame(0.1, annotation={"objects": [{"label": "]]]]}}}}" * 20, "box": [1, 2, 3, 4], "x": _nested(70)}]})
    lines = [
        json.dumps(frame(0.0)),
        json.dumps(deep),
        json.dumps(frame(0.2, annotation={"objects": [], "x": _nested(55)})),
    ]
    write_lines(tmp_path / "ds/sequences/test_00/frames.jsonl", lines)
    report = validate_dataset(tmp_path / "ds")
    assert [(p.line, "nested more than 64 levels deep" in p.message) for p in report.problems] == [(2, True)]
    assert [f.t for f in ds.sequence("test_00").frames()] == [0.0, 0.2]
