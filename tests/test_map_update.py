"""`vlmgloc update-map` end to end on a small dataset: update runs in the contract, estimates given, lineage."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.semantic.update_world import BEFORE, CAMERA, frames_seeing, loop_poses, room_map
from vlmgloc.cli import main
from vlmgloc.config import load_config
from vlmgloc.data import Dataset, DatasetWriter, validate_dataset
from vlmgloc.data.states import STATES, FrameState, read_states, write_states
from vlmgloc.errors import TrajectoryError
from vlmgloc.map_update import (
    SIGHTINGS_SUFFIX,
    mapping_camera_poses,
    poses_from_states,
    read_sightings,
    sightings_key,
    write_sightings,
)
from vlmgloc.semantic.detections import sightings_from_frames
from vlmgloc.semantic.semantic_map import SemanticMap

REMOVED = {k: v for k, v in BEFORE.items() if k != "box"}


def _mapping_frames(rng: np.random.Generator):
    poses = loop_poses()
    return [f.model_copy(update={"gt": tuple(p)}) for f, p in zip(frames_seeing(BEFORE, poses, rng), poses)]


def _states(poses: np.ndarray, t: np.ndarray, state: str = "converged") -> list[FrameState]:
    cov = np.diag([0.01, 0.01, 0.001])
    return [FrameState(float(ti), state, p, cov) for ti, p in zip(t, poses)]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(5)
    root = tmp_path_factory.mktemp("update-room")
    writer = DatasetWriter(root, "room", "lab", CAMERA, room_map())
    writer.write_sequence("mapping", _mapping_frames(rng), kind="mapping")
    estimates = root / "runs"
    for i in range(3):
        frames = frames_seeing(REMOVED, loop_poses(), rng)
        writer.write_sequence(f"update_{i:02d}", frames, kind="update")
        t = np.array([f.t for f in frames])
        write_states(estimates / f"update_{i:02d}.states.jsonl", _states(loop_poses(), t))
    writer.close()
    assert main(["build-map", str(root), "--encoder", "hashing", "--no-progress"]) == 0
    return root


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_update_runs_are_part_of_the_contract(dataset: Path) -> None:
    data = Dataset.open(dataset)
    assert data.update_names == ["update_00", "update_01", "update_02"]
    assert all(f.gt is None for f in data.sequence("update_00").load())
    report = validate_dataset(dataset)
    assert report.ok, report.problems
    kinds = {s.name: s.kind for s in report.sequences}
    assert kinds["update_01"] == "update" and kinds["mapping"] == "mapping"
    assert main(["validate", str(dataset)]) == 0


def test_update_map_from_given_estimates(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    original = _digest(dataset / "semantic_map")
    out = tmp_path / "updated"
    code = main(["update-map", str(dataset), "--estimates", str(dataset / "runs"), "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "retired 1" in printed and "re-raycast" in printed
    assert _digest(dataset / "semantic_map") == original  # the original map is never touched
    updated = SemanticMap.load(out)
    assert "brown cardboard box" not in {lm.label for lm in updated.landmarks}
    lineage = updated.lineage[-1]
    parent = hashlib.sha256((dataset / "semantic_map" / "meta.json").read_bytes()).hexdigest()
    assert lineage["parent_checksum"] == parent
    assert lineage["update_sequences"] == ["update_00", "update_01", "update_02"]
    assert lineage["time"].endswith("+00:00")
    report = json.loads((out / "update_report.json").read_text())
    assert report["counts"] == {"added": 0, "moved": 0, "retired": 1}
    assert 0 < report["cells_recomputed"] <= report["cells_total"]  # a 12 m room is all within camera range
    # a map updated twice keeps both records
    again = tmp_path / "again"
    assert main(["update-map", str(dataset), "--semantic-map", str(out), "--estimates", str(dataset / "runs"),
                 "--out", str(again)]) == 0  # fmt: skip
    assert len(SemanticMap.load(again).lineage) == 2


def test_update_map_refuses_to_overwrite_the_map_it_updates(dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = dataset / "semantic_map"
    code = main(["update-map", str(dataset), "--estimates", str(dataset / "runs"), "--out", str(folder)])
    assert code == 1 and "never overwritten" in capsys.readouterr().err


def test_missing_estimates_and_unknown_runs_are_clear_errors(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["update-map", str(dataset), "--estimates", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "update_00.states.jsonl" in capsys.readouterr().err
    assert main(["update-map", str(dataset), "--sequence", "nope", "--out", str(tmp_path / "o")]) == 1
    assert "no sequence 'nope'" in capsys.readouterr().err


def test_states_are_matched_to_frames_by_time(dataset: Path, tmp_path: Path) -> None:
    data = Dataset.open(dataset)
    frames = data.sequence("update_00").load()
    sightings = sightings_from_frames(frames, data.camera, data.domain, load_config("lab").perception)
    t = np.array([f.t for f in frames])
    poses = loop_poses()
    states = _states(poses, t)
    states[3] = FrameState(float(t[3]), "searching", poses[3], None)
    path = write_states(tmp_path / "s.states.jsonl", states[:-5])
    run = poses_from_states("update_00", sightings, path)
    assert run.confident.sum() == len(frames) - 6 and not run.confident[3] and not run.confident[-1]
    assert np.allclose(run.poses[0], poses[0]) and math.isclose(run.sigma_m[0], 0.1)
    late = write_states(tmp_path / "late.states.jsonl", _states(poses, t + 1000.0))
    with pytest.raises(TrajectoryError, match="no line of the states file matches"):
        poses_from_states("update_00", sightings, late)


def test_update_map_localizes_runs_it_has_no_estimates_for(
    tiny_lab: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "v2"
    assert main(["update-map", str(tiny_lab), "--sequence", "test_00", "--out", str(out)]) == 0
    report = json.loads((out / "update_report.json").read_text())
    assert [r["sequence"] for r in report["runs"]] == ["test_00"]
    assert report["runs"][0]["confident_frames"] > 0 and report["localize_s"] > 0
    assert report["counts"] == {"added": 0, "moved": 0, "retired": 0}  # one run is never enough for a change
    states = read_states(out / "runs" / "test_00.states.jsonl")  # kept for --estimates, with the sightings
    assert (out / "runs" / f"test_00{SIGHTINGS_SUFFIX}").is_file()
    frames = Dataset.open(tiny_lab).sequence("test_00").load()
    assert [s.t for s in states] == [f.t for f in frames]
    assert {s.state for s in states} <= set(STATES) and any(s.state == "converged" for s in states)
    confident = sum(s.state == "converged" for s in states)
    assert report["runs"][0]["confident_frames"] <= confident  # a claimed sigma above 1 m drops a frame too

    def no_parsing(*args: object, **kwargs: object) -> None:
        raise AssertionError("the frames were parsed again")

    monkeypatch.setattr("vlmgloc.map_update.sightings_from_frames", no_parsing)  # the kept sightings serve
    again = tmp_path / "again"
    args = ["update-map", str(tiny_lab), "--sequence", "test_00", "--estimates", str(out / "runs"), "--out", str(again)]
    assert main(args) == 0
    assert json.loads((again / "update_report.json").read_text())["runs"] == report["runs"]


def _sightings_of(dataset: Path, name: str = "update_00"):
    data = Dataset.open(dataset)
    sequence = data.sequence(name)
    perception = load_config("lab").perception
    sightings = sightings_from_frames(sequence.load(), data.camera, data.domain, perception)
    return sightings, sightings_key(sequence.frames_path, data.camera, data.domain, perception)


def test_saved_sightings_round_trip_and_are_keyed_on_frames_and_settings(
    dataset: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    sightings, key = _sightings_of(dataset)
    path = tmp_path / f"update_00{SIGHTINGS_SUFFIX}"
    write_sightings(path, sightings, key)
    back = read_sightings(path, key)
    assert back is not None and len(back) == len(sightings) > 0
    for name in ("t", "annotated", "answered", "frame", "bearing", "range_m", "span", "passes"):
        assert np.array_equal(getattr(back, name), getattr(sightings, name)), name
    assert (back.texts, back.perms, back.classes) == (sightings.texts, sightings.perms, sightings.classes)
    data = Dataset.open(dataset)
    stricter = load_config("lab").perception.model_copy(update={"min_confidence": 0.95})
    assert sightings_key(data.sequence("update_00").frames_path, data.camera, "lab", stricter) != key
    assert read_sightings(path, "another key") is None  # parsed from other frames or settings: parse again
    sightings.frame = sightings.frame + len(sightings.t)  # frame numbers beyond the run: not these frames
    write_sightings(path, sightings, key)
    with caplog.at_level("WARNING"):
        assert read_sightings(path, key) is None
    assert "inconsistent sightings" in caplog.text
    path.write_bytes(b"not an npz")
    with caplog.at_level("WARNING"):
        assert read_sightings(path, key) is None
    assert "unreadable sightings" in caplog.text


def _map_arrays(folder: Path):
    m = SemanticMap.load(folder)
    return [lm.to_dict() for lm in m.landmarks], m.strings, m.string_index, m.string_embeddings, m.class_vectors


def test_an_update_from_saved_sightings_equals_one_that_parses_the_frames(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    parsed = tmp_path / "parsed"
    assert main(["update-map", str(dataset), "--estimates", str(dataset / "runs"), "--out", str(parsed)]) == 0
    saved = tmp_path / "saved_runs"
    saved.mkdir()
    for i in range(3):
        name = f"update_{i:02d}"
        (saved / f"{name}.states.jsonl").write_bytes((dataset / "runs" / f"{name}.states.jsonl").read_bytes())
        sightings, key = _sightings_of(dataset, name)
        write_sightings(saved / f"{name}{SIGHTINGS_SUFFIX}", sightings, key)

    def no_parsing(*args: object, **kwargs: object) -> None:
        raise AssertionError("the frames were parsed again")

    monkeypatch.setattr("vlmgloc.map_update.sightings_from_frames", no_parsing)
    reused = tmp_path / "reused"
    assert main(["update-map", str(dataset), "--estimates", str(saved), "--out", str(reused)]) == 0
    first, second = _map_arrays(parsed), _map_arrays(reused)
    assert first[0] == second[0] and first[1] == second[1]
    assert all(np.array_equal(a, b) for a, b in zip(first[2:], second[2:]))
    report = json.loads((reused / "update_report.json").read_text())
    assert report["counts"] == json.loads((parsed / "update_report.json").read_text())["counts"]


def test_the_built_map_keeps_the_mapping_viewpoints_and_an_older_map_reads_the_mapping_run(
    dataset: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    built = SemanticMap.load(dataset / "semantic_map")
    assert built.mapping_viewpoints is not None
    assert np.array_equal(built.mapping_viewpoints, mapping_camera_poses(Dataset.open(dataset)))
    older = tmp_path / "older_map"
    built.mapping_viewpoints = None
    built.save(older)
    runs = str(dataset / "runs")
    assert main(["update-map", str(dataset), "--estimates", runs, "--out", str(tmp_path / "new")]) == 0
    with caplog.at_level("INFO", logger="vlmgloc.map_update"):
        code = main(["update-map", str(dataset), "--semantic-map", str(older), "--estimates", runs,
                     "--out", str(tmp_path / "old")])  # fmt: skip
    assert code == 0 and "records no mapping viewpoints" in caplog.text
    new, old = _map_arrays(tmp_path / "new"), _map_arrays(tmp_path / "old")
    assert new[0] == old[0] and new[1] == old[1]
    assert all(np.array_equal(a, b) for a, b in zip(new[2:], old[2:]))
    updated = SemanticMap.load(tmp_path / "new")
    assert updated.mapping_viewpoints is not None  # carried into the updated map for the next update
    assert np.array_equal(updated.mapping_viewpoints, SemanticMap.load(dataset / "semantic_map").mapping_viewpoints)


def test_the_saved_track_is_used_only_for_the_states_file_it_was_read_from(dataset: Path, tmp_path: Path) -> None:
    """A sightings file written with a run's states keeps its track (as read from that file): poses from it
    equal those read from the states; an edited states file (another SHA-256) is read, not the saved track."""
    from vlmgloc.map_update import read_track

    sightings, key = _sightings_of(dataset)
    states = tmp_path / "update_00.states.jsonl"
    states.write_bytes((dataset / "runs" / "update_00.states.jsonl").read_bytes())
    saved = tmp_path / f"update_00{SIGHTINGS_SUFFIX}"
    write_sightings(saved, sightings, key, states)
    assert read_track(saved, states) is not None
    from_track = poses_from_states("update_00", sightings, states, saved)
    from_file = poses_from_states("update_00", sightings, states)
    for name in ("poses", "confident", "sigma_m"):
        assert np.array_equal(getattr(from_track, name), getattr(from_file, name), equal_nan=True), name
    edited = read_states(states)
    edited[10] = FrameState(edited[10].t, "lost", edited[10].pose, edited[10].covariance)
    write_states(states, edited)
    assert read_track(saved, states) is None
    run = poses_from_states("update_00", sightings, states, saved)
    assert from_file.confident[10] and not run.confident[10]
    write_sightings(saved, sightings, key)  # written without states: no track
    assert read_track(saved, states) is None
