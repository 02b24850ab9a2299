"""The pipeline: annotations -> semantic observations (as the map is built) -> recorded frames through
the live core, and the `vlmgloc localize` command end to end on a tiny simulated lab with a real
semantic map (estimate, states file, and the same poses as the live core fed by hand)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.cli import main
from vlmgloc.config import load_config, preset
from vlmgloc.data import CameraModel, Dataset, Frame, read_tum
from vlmgloc.data.states import claim_summary, read_states, states_path
from vlmgloc.errors import LocalizationError
from vlmgloc.geometry import angle_diff
from vlmgloc.live import LiveLocalizer, LiveParams
from vlmgloc.perception.scene import SceneItem
from vlmgloc.pipeline import replay_frames
from vlmgloc.semantic.encoder import HashingEncoder
from vlmgloc.semantic.observations import (
    SemanticObservationBuilder,
    class_vector_of_items,
    semantic_frame_mask,
)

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


def test_frames_without_scans_still_step_and_give_nan_rows_without_a_pose():
    from tests.filter import world

    occupancy = world.build_map()
    drive = world.simulate_drive(occupancy, HashingEncoder(), np.random.default_rng(0))
    frames = [Frame(t=0.1 * i, odom=tuple(drive.odom[i])) for i in range(60)]
    live = LiveLocalizer(occupancy, None, preset("grocery"), params=LiveParams(method="amcl"))
    # frames without scans: AMCL has nothing to weigh with and never commits to a pose
    run = replay_frames(live, frames)
    assert run.t == pytest.approx(0.1 * np.arange(60)) and len(run.poses) == 60
    assert np.isnan(run.estimates).all() and all(p.pose is None for p in run.poses)
    travelled = np.hypot(*np.diff(drive.odom[:60, :2], axis=0).T).sum()
    # scan-less steps under AMCL's gate (0.25 m / 0.2 rad): the first frame, then one per gate crossing
    assert 1 < run.updates <= 1 + travelled / 0.25 + np.abs(np.diff(drive.odom[:60, 2])).sum() / 0.2
    assert [s.state for s in run.states()] == ["searching"] * 60
    with pytest.raises(LocalizationError, match="observations for"):
        replay_frames(live, frames, [None])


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


def test_localize_writes_the_poses_the_live_core_gives_when_fed_by_hand(tiny_lab: Path, tmp_path: Path, capsys):
    """docs/robot.md's loop (on_odometry, on_annotation, on_scan; default LiveParams, seed=S) gives
    exactly the poses `vlmgloc localize --seed S` writes, and its states file holds every frame."""
    from vlmgloc.localization import open_localization

    out = tmp_path / "est.tum"
    assert (
        main(["localize", str(tiny_lab), "--sequence", "test_00", "--seed", "4", "--out", str(out), "--no-progress"])
        == 0
    )
    printed = capsys.readouterr()
    said = printed.out + printed.err
    assert claim_summary(read_states(states_path(out))).describe() in " ".join(said.split())
    dataset = Dataset.open(tiny_lab)
    frames = dataset.sequence("test_00").load()
    setup = open_localization(dataset, "vlmgloc", load_config("lab"))
    assert setup.config.encoder.model == "hashing"  # the encoder the map was built with
    perceiver = setup.perceiver()
    live = LiveLocalizer(dataset.map, setup.semantic_map, setup.config, perceiver, LiveParams(), seed=4)
    by_hand = []
    for frame in frames:
        live.on_odometry(frame.t, frame.odom)
        if frame.annotation is not None:
            live.on_annotation(frame.t, frame.annotation)
        by_hand.append(live.on_scan(frame.t, frame.scan))
    written = read_tum(out)
    with_pose = [(f.t, p) for f, p in zip(frames, by_hand) if p.pose is not None]
    assert len(written.t) == len(with_pose) > 0
    np.testing.assert_array_equal(written.t, [t for t, _ in with_pose])
    np.testing.assert_allclose(written.poses, [p.pose for _, p in with_pose], rtol=0, atol=1e-6)  # TUM: 6 decimals
    assert sum(p.semantic_applied for p in by_hand) == semantic_frame_mask(frames, 5).sum()
    states = read_states(states_path(out))
    assert [s.t for s in states] == [f.t for f in frames]
    assert [s.state for s in states] == [p.state.value for p in by_hand]
    assert [s.withheld for s in states] == [p.withheld for p in by_hand]
    assert all((p.withheld is None) == p.converged for p in by_hand if p.updated)
    assert {"confirming", None} <= {p.withheld for p in by_hand}
    for s, p in zip(states, by_hand):  # full precision: the very same numbers
        assert (s.pose is None) == (p.pose is None) and (s.covariance is None) == (p.covariance is None)
        if p.pose is not None:
            np.testing.assert_array_equal(s.pose, p.pose)
        if p.covariance is not None:
            np.testing.assert_array_equal(s.covariance, p.covariance)
    assert any(s.state == "converged" for s in states)


def test_the_driver_is_what_localize_and_the_evaluation_run(tiny_lab: Path, tmp_path: Path):
    from vlmgloc import pipeline

    dataset = Dataset.open(tiny_lab)
    config = load_config("lab")
    result = pipeline.run(dataset, "test_00", "vlmgloc", config, seed=4, out=tmp_path / "est.tum")
    assert config.encoder.model == "hashing"  # the encoder the map was built with
    assert result.estimate_path.is_file() and result.config_path == tmp_path / "est.config.yaml"
    assert result.states_path == tmp_path / "est.states.jsonl" and result.states_path.is_file()
    assert len(read_tum(result.estimate_path).t) == int(result.has_pose.sum()) > 0
    assert 0 < result.semantic_steps < len(result.run.t)
    assert result.semantic_steps == sum(o is not None for o in result.observations)  # none dropped
    again = pipeline.run(dataset, "test_00", "vlmgloc", config, seed=4)
    np.testing.assert_array_equal(again.run.estimates, result.run.estimates)
    amcl = pipeline.run(dataset, "test_00", "amcl", config, seed=4)
    assert amcl.observations is None and amcl.estimate_path is None and amcl.semantic_steps == 0
    with pytest.raises(LocalizationError, match="unknown method 'ekf'"):
        pipeline.run(dataset, "test_00", "ekf", config)
