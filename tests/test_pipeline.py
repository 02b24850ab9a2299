"""The pipeline: annotations -> semantic observations (as the map is built) -> localizer steps, and the
`vlmgloc localize` command end to end on a tiny simulated lab with a real semantic map."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.cli import main
from vlmgloc.config import load_config, preset
from vlmgloc.data import CameraModel, Dataset, Frame, read_tum
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.localizer import make_localizer
from vlmgloc.geometry import angle_diff
from vlmgloc.perception.scene import SceneItem
from vlmgloc.pipeline import (
    SemanticObservationBuilder,
    class_vector_of_items,
    run_sequence,
    semantic_frame_mask,
)
from vlmgloc.semantic.encoder import HashingEncoder

CAMERA = CameraModel(hfov_deg=90.0, width=640, height=480)


def lab_frame(t: float, objects: list[dict] | None) -> Frame:
    return Frame(t=t, odom=(t, 0.0, 0.0), annotation=None if objects is None else {"objects": objects})


def test_semantic_frames_are_every_nth_annotated_frame():
    frames = [lab_frame(float(i), [] if i not in (1, 2) else None) for i in range(12)]
    # annotated: 0, 3, 4, ..., 11 -> ranks 0..9 -> every 5th: frames 0 and 7
    assert list(np.flatnonzero(semantic_frame_mask(frames, 5))) == [0, 7]
    assert semantic_frame_mask(frames, 1).sum() == 10


def test_class_vector_of_items_hand_worked():
    items = [
        SceneItem("a", cls="chair", bearing=0.2, depth=2.0),
        SceneItem("b", cls="chair", bearing=-0.4, depth=None),
        SceneItem("c", cls="door", bearing=None, depth=4.0),
        SceneItem("d", cls="plant", bearing=0.1, depth=1.0),
    ]
    vec = class_vector_of_items(items, ["chair", "desk", "door"])
    assert vec[0] == pytest.approx([2.0, 2.0, -0.1])
    assert vec[1, 0] == 0 and math.isnan(vec[1, 1])
    assert vec[2] == pytest.approx([1.0, 4.0, 0.0])


def test_builder_filters_like_the_map_and_encodes_each_text_once():
    class CountingEncoder(HashingEncoder):
        calls: list[list[str]] = []

        def encode(self, texts, progress=False):
            self.calls.append(list(texts))
            return super().encode(texts)

    encoder = CountingEncoder()
    objects = [
        {"box": [100, 100, 400, 300], "label": "yellow flammables cabinet", "perm": "S", "conf": 0.9, "depth_m": 3.0},
        {"box": [100, 600, 400, 800], "label": "person walking", "perm": "D", "conf": 0.9},
        {"box": [100, 400, 400, 500], "label": "office chair", "perm": "QS", "conf": 0.1},
    ]
    frames = [lab_frame(float(i), objects) for i in range(11)] + [lab_frame(11.0, [])]
    config = preset("lab", semantic={"semantic_interval": 5})
    builder = SemanticObservationBuilder(config, encoder, ["cabinet", "chair", "door"], CAMERA, "lab")
    obs = builder.build_observations(frames)
    assert [i for i, o in enumerate(obs) if o is not None] == [0, 5, 10]
    assert obs[0].text == "[Static] yellow flammables cabinet"  # dynamic and low-confidence items dropped
    assert encoder.calls == [["[Static] yellow flammables cabinet"]]
    assert np.allclose(obs[0].embedding, HashingEncoder().encode([obs[0].text])[0])
    bearing = math.atan((320 - 0.5 * (100 + 300) / 1000 * 640) / CAMERA.fx)
    # depth_m 3.0 is z-depth: the class vector holds the ground-plane range 3 / cos(bearing)
    assert obs[5].class_vector[0] == pytest.approx([1.0, 3.0 / math.cos(bearing), bearing])
    assert obs[5].class_vector[1, 0] == 0 and obs[0].stamp == 0.0
    empty = builder.build_observations([lab_frame(0.0, [])])[0]
    assert empty.text == "" and empty.embedding is None and empty.class_vector is None


def test_run_sequence_returns_nan_rows_before_the_first_estimate():
    from tests.filter import world

    occupancy = world.build_map()
    drive = world.simulate_drive(occupancy, HashingEncoder(), np.random.default_rng(0))
    frames = [Frame(t=0.1 * i, odom=tuple(drive.odom[i])) for i in range(60)]
    loc = make_localizer("amcl", occupancy, None, preset("grocery"), np.random.default_rng(0))
    # frames without scans: AMCL has nothing to weigh with and never commits to a pose
    t, estimates, per_frame = run_sequence(loc, frames, None)
    assert t == pytest.approx(0.1 * np.arange(60)) and len(per_frame) == 60
    assert np.isnan(estimates).all() and all(e.pose is None for e in per_frame)
    with pytest.raises(LocalizationError, match="observations for"):
        run_sequence(loc, frames, [None])


def errors(root: Path, estimate: Path) -> tuple[np.ndarray, np.ndarray]:
    frames = Dataset.open(root).sequence("test_00").load()
    gt = {round(f.t, 6): np.array(f.gt) for f in frames}
    traj = read_tum(estimate)
    truth = np.array([gt[round(t, 6)] for t in traj.t])
    return np.hypot(*(traj.poses[:, :2] - truth[:, :2]).T), np.abs(angle_diff(traj.poses[:, 2], truth[:, 2]))


def test_localize_command_end_to_end(tiny_lab: Path, tmp_path: Path):
    out = tmp_path / "vlm.tum"
    assert (
        main(
            [
                "localize",
                str(tiny_lab),
                "--sequence",
                "test_00",
                "--method",
                "vlmgloc",
                "--recovery",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    config = load_config(path=tmp_path / "vlm.config.yaml")
    assert config.recovery.enabled and config.encoder.model == "hashing"
    t_err, r_err = errors(tiny_lab, out)
    n_frames = len(Dataset.open(tiny_lab).sequence("test_00").load())
    assert 0 < len(t_err) <= n_frames
    assert t_err[-10:].max() < 1.0 and r_err[-10:].max() < np.pi / 4
    amcl = tmp_path / "amcl.tum"
    assert (
        main(
            [
                "localize",
                str(tiny_lab),
                "--sequence",
                "test_00",
                "--method",
                "amcl",
                "--seed",
                "1",
                "--out",
                str(amcl),
                "--no-progress",
            ]
        )
        == 0
    )
    assert amcl.is_file() and (tmp_path / "amcl.config.yaml").is_file()


def test_localize_command_reports_bad_input(tiny_lab: Path, tmp_path: Path, capsys):
    assert (
        main(
            [
                "localize",
                str(tiny_lab),
                "--sequence",
                "nope",
                "--method",
                "amcl",
                "--out",
                str(tmp_path / "x.tum"),
                "--no-progress",
            ]
        )
        == 1
    )
    assert "no sequence 'nope'" in capsys.readouterr().err
    assert (
        main(
            [
                "localize",
                str(tiny_lab),
                "--sequence",
                "test_00",
                "--method",
                "fcs",
                "--semantic-map",
                str(tmp_path / "missing"),
                "--out",
                str(tmp_path / "x.tum"),
                "--no-progress",
            ]
        )
        == 1
    )
    assert "meta.json is missing): build one with `vlmgloc build-map DATASET`" in capsys.readouterr().err
    assert (
        main(
            [
                "localize",
                str(tiny_lab),
                "--sequence",
                "test_00",
                "--method",
                "ekf",
                "--out",
                str(tmp_path / "x.tum"),
                "--no-progress",
            ]
        )
        == 1
    )


def test_the_driver_is_what_localize_and_the_evaluation_run(tiny_lab: Path, tmp_path: Path):
    from vlmgloc import pipeline
    from vlmgloc.semantic.semantic_map import SemanticMap

    dataset = Dataset.open(tiny_lab)
    config = load_config("lab")
    result = pipeline.run(dataset, "test_00", "vlmgloc", config, seed=4, out=tmp_path / "est.tum")
    assert config.encoder.model == "hashing"  # the encoder the map was built with
    assert result.estimate_path.is_file() and result.config_path == tmp_path / "est.config.yaml"
    assert len(read_tum(result.estimate_path).t) == int(result.has_pose.sum()) > 0
    assert 0 < result.semantic_steps < len(result.run.t)
    # the same steps by hand, with the same seed: the same estimates
    frames = dataset.sequence("test_00").load()
    smap = SemanticMap.load(tiny_lab / "semantic_map", occupancy_map=dataset.map)
    observations = pipeline.build_observations(dataset, frames, config, smap, HashingEncoder())
    by_hand = run_sequence(
        make_localizer("vlmgloc", dataset.map, smap, config, np.random.default_rng(4)), frames, observations
    )
    np.testing.assert_array_equal(by_hand.estimates, result.run.estimates)
    amcl = pipeline.run(dataset, "test_00", "amcl", config, seed=4)
    assert amcl.observations is None and amcl.estimate_path is None and amcl.semantic_steps == 0
    with pytest.raises(LocalizationError, match="unknown method 'ekf'"):
        pipeline.run(dataset, "test_00", "ekf", config)
