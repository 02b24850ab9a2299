"""The shift recorder: a live (pose, state, annotation) stream written as an update run that update-map reads."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.filter import world
from vlmgloc.config import preset
from vlmgloc.data import CameraModel, Dataset, DatasetWriter, Scan, read_tum
from vlmgloc.data.states import read_states
from vlmgloc.data.writer import write_dataset_info
from vlmgloc.errors import DatasetError
from vlmgloc.live import LiveLocalizer, LivePose, LiveState, Perceiver
from vlmgloc.live.shift_recorder import ESTIMATES_FILE, FRAMES_FILE, STATES_FILE, ShiftRecorder
from vlmgloc.map_update import poses_from_states
from vlmgloc.semantic.detections import sightings_from_frames

ANNOTATION = {"objects": [{"box": [300, 450, 700, 550], "label": "red bike", "perm": "QS", "conf": 0.9}]}


def _pose(t: float, state: LiveState, updated: bool = True) -> LivePose:
    converged = state is LiveState.converged
    return LivePose(
        stamp=t,
        pose=np.array([t, 1.0, 0.0]) if converged else None,
        covariance=np.eye(3) * 0.01 if converged else None,
        state=state,
        map_to_odom=None,
        odom=np.array([t, 0.0, 0.0]),
        mode_weight=0.9,
        spread_m=0.1,
        n_particles=500,
        updated=updated,
    )


def _scan() -> Scan:
    return Scan(angle_min=-1.0, angle_increment=1.0, range_max=10.0, ranges=[1.0, None, 2.0])


def test_a_recorded_shift_is_an_update_run(tmp_path: Path) -> None:
    folder = tmp_path / "sequences" / "shift"
    recorder = ShiftRecorder(folder, window_s=2.0)
    for i in range(20):
        t = 0.5 * i
        recorder.on_scan(t, _scan())
        recorder(_pose(t, LiveState.searching if i < 5 else LiveState.converged, updated=i % 4 != 3))
        if i == 14:
            recorder.on_annotation(5.6, ANNOTATION)  # captured at 5.6 s, answered at 7.0 s: joins the 5.5 s frame
    recorder(_pose(9.0, LiveState.converged))  # not after the last stamp: ignored
    recorder.close()
    frames_text = (folder / FRAMES_FILE).read_text().splitlines()
    kept = [0.5 * i for i in range(20) if i % 4 != 3 or i == 11]  # frames without a step are dropped unless annotated
    assert len(frames_text) == len(kept) == recorder.frames_written

    writer = DatasetWriter(
        tmp_path, "room", "lab", CameraModel(hfov_deg=80.0, width=640, height=480), world.build_map()
    )
    dataset = writer.close()
    info = dataset.info.model_copy(
        update={"sequences": dataset.info.sequences.model_copy(update={"update": ["shift"]})}
    )
    write_dataset_info(tmp_path, info)
    frames = Dataset.open(tmp_path).sequence("shift").load()
    assert [f.t for f in frames] == kept
    assert all(f.gt is None and f.scan is not None for f in frames)
    annotated = [f for f in frames if f.annotation is not None]
    assert [f.t for f in annotated] == [5.5] and annotated[0].annotation == ANNOTATION
    states = read_states(folder / STATES_FILE)
    assert [s.state for s in states][:4] == ["searching"] * 4 and states[-1].state == "converged"
    tum = read_tum(folder / ESTIMATES_FILE)
    assert len(tum) == sum(s.pose is not None for s in states)
    sightings = sightings_from_frames(frames, dataset.camera, "lab", preset("lab").perception)
    run = poses_from_states("shift", sightings, folder / STATES_FILE)
    assert run.confident.tolist() == [s.state == "converged" for s in states]
    assert math.isclose(run.sigma_m[-1], 0.1)


def test_late_answers_without_a_held_frame_are_counted_not_misplaced(tmp_path: Path) -> None:
    recorder = ShiftRecorder(tmp_path / "shift", window_s=1.0)
    for i in range(10):
        recorder(_pose(float(i), LiveState.converged))
    recorder.on_annotation(0.0, ANNOTATION)  # frame 0 left the window long ago
    recorder.close()
    assert recorder.annotations_dropped == 1
    assert all('"annotation"' not in line for line in (tmp_path / "shift" / FRAMES_FILE).read_text().splitlines())


def test_an_existing_recording_is_never_overwritten(tmp_path: Path) -> None:
    ShiftRecorder(tmp_path / "shift").close()
    with pytest.raises(DatasetError, match="holds a recording already"):
        ShiftRecorder(tmp_path / "shift")


def test_attached_to_the_live_core(tmp_path: Path) -> None:
    occupancy = world.build_map()
    encoder = world.HashingEncoder()
    smap = world.build_semantic_map(occupancy, encoder)
    config = preset("lab")
    perceiver = Perceiver(None, config, encoder, smap.class_names, None, "lab")
    live = LiveLocalizer(occupancy, smap, config, perceiver=perceiver)
    recorder = ShiftRecorder(tmp_path / "shift", window_s=0.5)
    detach = recorder.attach(live)
    scan = _scan()
    for i in range(6):
        t = 0.2 * i
        live.on_odometry(t, [0.1 * i, 0.0, 0.0])
        if i == 2:
            live.on_annotation(t, ANNOTATION)
        recorder.on_scan(t, scan)
        live.on_scan(t, scan)
    detach()
    live.on_odometry(2.0, [1.0, 0.0, 0.0])
    live.on_scan(2.0, scan)  # after detach: not recorded
    recorder.close()
    lines = (tmp_path / "shift" / FRAMES_FILE).read_text().splitlines()
    assert 1 <= len(lines) <= 6 and all('"t":2.0' not in line for line in lines)
    assert sum('"annotation"' in line for line in lines) == 1
    assert len(read_states(tmp_path / "shift" / STATES_FILE)) == len(lines)


def test_the_ros_node_takes_a_record_shift_parameter(tmp_path: Path) -> None:
    from vlmgloc.ros.params import NodeParams

    assert NodeParams().record_shift is None
    assert NodeParams.from_mapping({"record_shift": str(tmp_path / "shift")}).record_shift == str(tmp_path / "shift")
