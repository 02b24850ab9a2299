"""The observer group the CLI flags make, and the feed from the live core's answers."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.data import Scan
from vlmgloc.errors import VisualizationError
from vlmgloc.maps import OccupancyMap
from vlmgloc.steps import StepRecord
from vlmgloc.viz.observers import LivePoseFeed, run_observers


def test_flags_make_the_observers_and_wrong_suffixes_are_refused(tmp_path: Path) -> None:
    occupancy = OccupancyMap.from_array(np.zeros((10, 10), dtype=np.int8), 0.1, (0.0, 0.0, 0.0))
    assert not run_observers(occupancy)
    with pytest.raises(VisualizationError, match=r"--record must name a \.mcap file"):
        run_observers(occupancy, record=tmp_path / "run.bag")
    with pytest.raises(VisualizationError, match=r"\.npz"):
        run_observers(occupancy, save_particles=tmp_path / "run.npy")
    pytest.importorskip("foxglove")
    said = []
    with run_observers(
        occupancy,
        foxglove=True,
        foxglove_port=0,
        record=tmp_path / "run.mcap",
        save_particles=tmp_path / "run.npz",
        say=said.append,
    ) as group:
        assert [type(o).__name__ for o in group.observers] == ["FoxglovePublisher", "ParticleRecorder"]
        assert group.observers[0].speed == 1.0  # serving: paced to data time
        group.on_step(StepRecord(0, 0.0, particles=np.zeros((5, 3))))
    assert "ws://127.0.0.1:" in said[0] and (tmp_path / "run.mcap").is_file() and (tmp_path / "run.npz").is_file()


@dataclass
class FakeLivePose:  # the fields of vlmgloc.live.LivePose the feed reads
    stamp: float
    pose: np.ndarray | None
    covariance: np.ndarray | None
    spread_m: float
    converged: bool
    scene_text: str
    semantic_applied: bool
    semantic_delay_s: float


def test_live_pose_feed_builds_records_with_the_latest_scan_and_image() -> None:
    class Live:
        def particle_cloud(self):
            return np.ones((4, 3)), np.full(4, 0.25)

    seen: list[StepRecord] = []

    class Collect:
        def on_step(self, record):
            seen.append(record)

        def close(self):
            pass

    feed = LivePoseFeed(Live(), Collect())
    feed.on_scan(1.5, Scan(angle_min=0.0, angle_increment=math.pi / 2, range_max=5.0, ranges=[1.0, 2.0]))
    feed.on_image(1.4, b"jpegbytes")
    feed(FakeLivePose(1.5, np.array([1.0, 2.0, 0.5]), np.eye(3) * 0.01, 0.2, True, "a door", True, 3.2))
    feed(FakeLivePose(1.6, None, None, math.inf, False, "a door", False, math.nan))
    first, second = seen
    assert first.index == 0 and first.t == 1.5 and first.converged and first.particles.shape == (4, 3)
    assert first.scene_text == "a door" and first.vlm_latency_s == 3.2 and first.image == b"jpegbytes"
    assert first.scan_points == pytest.approx(np.array([[1.0, 0.0], [0.0, 2.0]]))
    assert second.index == 1 and second.pose is None and second.scene_text is None and second.image is None


def test_the_ros1_command_hands_the_view_to_the_node_as_a_live_observer(viz_lab: Path, tmp_path: Path) -> None:
    """What `vlmgloc ros1 --record` wires up, driven here without ROS as the node drives it: the setup's
    observers added to the core, told each scan before the core gets it."""
    mcap_reader = pytest.importorskip("mcap.reader")
    pytest.importorskip("foxglove")
    from vlmgloc.commands.ros1 import _with_view
    from vlmgloc.data import Dataset
    from vlmgloc.ros.params import load_node_params
    from vlmgloc.ros.setup import build_live

    setup = build_live(viz_lab, load_node_params(None), vlm="none", threaded=False)
    views: list = []
    assert _with_view(setup, views, False, 0, None) is setup and views == []  # nothing asked: untouched
    viewed = _with_view(setup, views, False, 0, tmp_path / "node.mcap")
    (feed,) = viewed.observers
    assert isinstance(feed, LivePoseFeed) and viewed.live is setup.live  # the core itself, no wrapper
    viewed.live.add_observer(feed)
    frames = Dataset.open(viz_lab).sequence("test_00").load()[:30]
    answers = 0
    for frame in frames:
        viewed.live.on_odometry(frame.t, frame.odom_array())
        feed.on_scan(frame.t, frame.scan)
        answers += viewed.live.on_scan(frame.t, frame.scan) is not None
    for view in views:
        view.close()
    counts: dict[str, int] = {}
    with (tmp_path / "node.mcap").open("rb") as handle:
        for _, channel, _ in mcap_reader.make_reader(handle).iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert answers == 30 and counts["/particles"] == 30 and counts["/map"] == 1


def test_localize_refuses_bad_view_outputs_before_any_work(viz_lab: Path, tmp_path: Path, capsys) -> None:
    from vlmgloc.cli import main

    base = ["localize", str(viz_lab), "--sequence", "test_00", "--out", str(tmp_path / "e.tum"), "--no-progress"]
    assert main(base + ["--record", str(viz_lab / "sequences" / "test_00" / "view.mcap")]) == 1
    assert "would overwrite the dataset's own files" in capsys.readouterr().err
    assert main(base + ["--save-particles", str(tmp_path / "run.npy")]) == 1
    assert "--save-particles must name a .npz file" in capsys.readouterr().err
    assert not (tmp_path / "e.tum").exists()
