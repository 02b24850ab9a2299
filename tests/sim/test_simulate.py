"""End to end: simulated datasets validate, are deterministic, and carry the promised content."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.fixtures.worlds import small_config
from vlmgloc.cli import main
from vlmgloc.data import Dataset, validate_dataset
from vlmgloc.errors import ConfigError
from vlmgloc.sim import render_world, simulate
from vlmgloc.sim.simulate import plan_test, stream


@pytest.mark.parametrize("fixture", ["small_lab", "small_grocery"])
def test_simulated_datasets_validate(fixture: str, request: pytest.FixtureRequest) -> None:
    root: Path = request.getfixturevalue(fixture)
    report = validate_dataset(root)
    assert report.ok, report.problems[:5]
    dataset = Dataset.open(root)
    assert dataset.mapping_names == ["mapping"]
    assert dataset.test_names == ["test_00", "test_01"]
    assert all(s.annotated == s.frames == s.scans == s.with_gt for s in report.sequences)
    info = yaml.safe_load((root / "dataset.yaml").read_text())
    hfov = 80.5 if dataset.domain == "lab" else 60.0
    assert info["camera"]["hfov_deg"] == hfov
    assert dataset.camera.fx == pytest.approx(320 / np.tan(np.radians(hfov / 2)))
    truth = json.loads((root / "sim" / "world.json").read_text())
    assert truth["objects"] and {"id", "cls", "x", "y", "perm", "attributes"} <= set(truth["objects"][0])
    assert json.loads((root / "sim" / "config.json").read_text())["seed"] == 3


def test_mapping_has_two_independent_passes_that_are_phrased_differently(small_lab: Path) -> None:
    frames = Dataset.open(small_lab).sequence("mapping").load()
    assert all(f.extra_annotations and len(f.extra_annotations) == 1 for f in frames)
    first = [o["label"] for f in frames for o in f.annotation["objects"]]
    second = [o["label"] for f in frames for o in f.extra_annotations[0]["objects"]]
    assert len(first) > 500 and len(second) > 500
    same_frames = np.mean(
        [
            sorted(o["label"] for o in f.annotation["objects"])
            == sorted(o["label"] for o in f.extra_annotations[0]["objects"])
            for f in frames
            if f.annotation["objects"]
        ]
    )
    assert same_frames < 0.3
    assert len(set(first) & set(second)) < 0.8 * len(set(first))
    tests = Dataset.open(small_lab).sequence("test_00").load()
    assert all(f.extra_annotations is None for f in tests)


def test_lab_frames_look_like_vlm_output(small_lab: Path) -> None:
    dataset = Dataset.open(small_lab)
    objs = [
        o
        for s in dataset.test_sequences() + dataset.mapping_sequences()
        for f in s.frames()
        for o in f.annotation["objects"]
    ]
    perms = {o["perm"] for o in objs}
    assert perms == {"S", "QS", "D"}
    assert all(0 <= v <= 1000 for o in objs for v in o["box"])
    assert all(0.0 <= o["conf"] <= 1.0 for o in objs)
    assert 0.01 < np.mean([o["conf"] < 0.3 for o in objs]) < 0.25
    truth = {o["description"] for o in json.loads((small_lab / "sim" / "world.json").read_text())["objects"]}
    copied = np.mean([o["label"] in truth for o in objs])
    assert copied < 0.25


def test_grocery_frames_look_like_the_crop_grid(small_grocery: Path) -> None:
    dataset = Dataset.open(small_grocery)
    frames = dataset.sequence("mapping").load()
    anns = [f.annotation for f in frames]
    assert max(len(a["products"]) for a in anns) <= 24
    assert any(not a["suitable_for_localization"] for a in anns)
    products = [p for a in anns for p in a["products"]]
    blurry = np.mean([p["is_blurry"] for p in products])
    assert 0.1 < blurry < 0.6
    assert all(p["id"] == f"C{i}" for a in anns for i, p in enumerate(a["products"]))
    assert len({p["product_name"] for p in products}) > 100
    beams = {len(f.scan.ranges) for f in frames}
    assert beams == {64}
    ranges = np.concatenate([f.scan.ranges_array() for f in frames])
    assert 0.02 < np.mean(np.isnan(ranges)) < 0.9


def test_same_seed_same_bytes_other_seed_other_data(tmp_path: Path) -> None:
    cfg = small_config("grocery", grocery={"n_gondolas": 2, "width_m": 9.0, "height_m": 8.6})
    a = simulate("grocery", tmp_path / "a", seed=11, n_trajectories=1, config=cfg, progress=False)
    b = simulate("grocery", tmp_path / "b", seed=11, n_trajectories=1, config=cfg, progress=False)
    c = simulate("grocery", tmp_path / "c", seed=12, n_trajectories=1, config=cfg, progress=False)
    for name in ("mapping", "test_00"):
        fa = (a.root / "sequences" / name / "frames.jsonl").read_bytes()
        assert fa == (b.root / "sequences" / name / "frames.jsonl").read_bytes()
        assert fa != (c.root / "sequences" / name / "frames.jsonl").read_bytes()
    assert (a.root / "map.pgm").read_bytes() == (b.root / "map.pgm").read_bytes()


def test_test_trajectories_do_not_depend_on_how_many_are_made() -> None:
    cfg = small_config("lab")
    from vlmgloc.sim.simulate import make_world

    world = make_world(cfg, stream(5, 0))
    one = plan_test(world, cfg, stream(5, 100 + 1))
    again = plan_test(world, cfg, stream(5, 100 + 1))
    np.testing.assert_array_equal(one.gt, again.gt)
    assert 12.0 <= one.times[-1] - one.times[0] + 0.2 <= 16.0 + 0.2
    speeds = np.hypot(*np.diff(one.gt[:, :2], axis=0).T) * cfg.frame_rate_hz
    assert np.percentile(speeds, 95) < 1.6 * cfg.test_motion.speed_mps


def test_month_later_tests_see_the_changed_world(small_lab: Path) -> None:
    later = json.loads((small_lab / "sim" / "world_test.json").read_text())
    assert later["changes"]["moved"] or later["changes"]["added"]
    before = {o["id"]: o for o in json.loads((small_lab / "sim" / "world.json").read_text())["objects"]}
    after = {o["id"]: o for o in later["objects"]}
    for oid, obj in before.items():
        if obj["perm"] == "S":
            assert (after[oid]["x"], after[oid]["y"]) == (obj["x"], obj["y"])


def test_bad_arguments_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        simulate("lab", tmp_path / "x", config=small_config("grocery"), progress=False)
    with pytest.raises(ConfigError):
        simulate("lab", tmp_path / "y", config=small_config("lab", lab={"n_cubicle_blocks": 9}), progress=False)
    assert main(["simulate", "--domain", "mall", "--out", str(tmp_path / "z")]) == 1


def test_cli_writes_a_valid_dataset_and_a_picture(tmp_path: Path) -> None:
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text(
        yaml.safe_dump({"grocery": {"n_gondolas": 2, "width_m": 9.0, "height_m": 8.6}, "test_duration_s": [10.0, 12.0]})
    )
    out = tmp_path / "ds"
    code = main(
        [
            "simulate",
            "--domain",
            "grocery",
            "--out",
            str(out),
            "--seed",
            "2",
            "--trajectories",
            "1",
            "--config",
            str(cfg_file),
            "--plot",
            "--quiet",
        ]
    )
    assert code == 0
    assert validate_dataset(out).ok
    assert (out / "world.png").stat().st_size > 10_000
    assert main(["validate", str(out)]) == 0


def test_render_world_draws_a_world(tmp_path: Path) -> None:
    from vlmgloc.sim.simulate import make_world

    world = make_world(small_config("lab"), stream(0, 0))
    path = render_world(world, tmp_path / "lab.png")
    assert path.stat().st_size > 10_000


def test_kidnapped_robot_trajectories(tmp_path: Path) -> None:
    cfg = small_config("grocery", kidnap={"after_s": [8.0, 10.0], "tail_s": 6.0, "min_distance_m": 5.0})
    dataset = simulate("grocery", tmp_path / "kid", seed=4, n_trajectories=2, config=cfg, progress=False, kidnap=True)
    assert validate_dataset(dataset.root).ok
    for sequence in dataset.test_sequences():
        frames = sequence.load()
        t = np.array([f.t for f in frames])
        gt = np.array([f.gt for f in frames])
        odom = np.array([f.odom for f in frames])
        (kidnap_t,) = sequence.event_times("kidnap")
        k = int(np.searchsorted(t, kidnap_t))
        assert 8.0 <= kidnap_t - t[0] <= 10.0 + 0.2 and t[-1] - kidnap_t == pytest.approx(6.0 - 0.2, abs=0.21)
        assert np.hypot(*(gt[k, :2] - gt[k - 1, :2])) >= 5.0  # the ground truth jumps
        np.testing.assert_array_equal(odom[k], odom[k - 1])  # odometry sees no motion across it
        steps = np.hypot(*np.diff(odom[:, :2], axis=0).T)
        assert steps.max() < 0.5  # and stays continuous everywhere
        assert np.all(np.diff(t) > 0)
    again = simulate("grocery", tmp_path / "kid2", seed=4, n_trajectories=2, config=cfg, progress=False, kidnap=True)
    assert (again.root / "sequences/test_01/frames.jsonl").read_bytes() == (
        dataset.root / "sequences/test_01/frames.jsonl"
    ).read_bytes()
    info = yaml.safe_load((dataset.root / "dataset.yaml").read_text())
    assert set(info["events"]) == {"test_00", "test_01"} and info["events"]["test_00"][0]["kind"] == "kidnap"


def test_events_must_name_listed_sequences(small_lab: Path, tmp_path: Path) -> None:
    import shutil

    from vlmgloc.errors import DatasetError

    root = tmp_path / "copy"
    shutil.copytree(small_lab, root)
    info = yaml.safe_load((root / "dataset.yaml").read_text())
    info["events"] = {"test_99": [{"t": 1.0, "kind": "kidnap"}]}
    (root / "dataset.yaml").write_text(yaml.safe_dump(info))
    with pytest.raises(DatasetError, match="test_99"):
        Dataset.open(root)
    info["events"] = {"test_00": [{"t": 3.0, "kind": "kidnap"}]}
    (root / "dataset.yaml").write_text(yaml.safe_dump(info))
    assert Dataset.open(root).sequence("test_00").event_times("kidnap") == [3.0]
    assert Dataset.open(root).sequence("test_01").events == []
