"""localize-bag: a ROS 2 bag (MCAP and sqlite3) and a ROS 1 bag of a simulated run in, a rosbag2 MCAP
out, read back with rosbags: topics, types, stamps, frames, latched map, and the pose against truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.ros.harness import write_input_bag
from vlmgloc.cli import main
from vlmgloc.data import Dataset
from vlmgloc.data.rosbag.topics import BagTopics
from vlmgloc.errors import ImportDataError
from vlmgloc.geometry import se2_compose
from vlmgloc.ros.bag import LOCALIZE_BAG_TOPICS, OUTPUT_TOPICS, resolve_topics
from vlmgloc.ros.messages import bad_scan_line, pose_of, stamp_seconds

pytest.importorskip("rosbags")


def read_output(path: Path):
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for connection, ns, raw in reader.messages():
            out.setdefault(connection.topic, []).append((ns, reader.deserialize(raw, connection.msgtype)))
    return types, qos, out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_localize_bag_writes_a_playable_mcap(storage, lab_with_images: Path, tmp_path: Path, capsys):
    frames = Dataset.open(lab_with_images).sequence("test_00").load()
    if storage != "mcap":
        frames = frames[:60]  # the other readers: a shorter run is enough
    bag = write_input_bag(tmp_path / ("in.bag" if storage == "ros1" else "in"), frames, storage)
    out = tmp_path / "out.mcap"
    assert main(["localize-bag", str(bag), "--dataset", str(lab_with_images), "--out", str(out)]) == 0
    folder = tmp_path / "out"
    assert (folder / "out.mcap").is_file() and (folder / "metadata.yaml").is_file()
    assert "first converged at t =" in " ".join(capsys.readouterr().err.split())
    types, qos, msgs = read_output(folder)
    assert types == OUTPUT_TOPICS and "/amcl_pose" in types and "/particle_cloud" in types  # nav2's names
    assert qos["/map"][0].durability.name == "TRANSIENT_LOCAL"
    ((map_ns, grid),) = msgs["/map"]
    occupancy = Dataset.open(lab_with_images).map
    assert (grid.info.width, grid.info.height) == occupancy.grid.shape[::-1]
    assert np.array_equal(grid.data.reshape(occupancy.grid.shape), occupancy.grid) and grid.header.frame_id == "map"
    markers = msgs["/vlmgloc/landmarks"][0][1].markers
    assert len(markers) > 10 and any(m.text for m in markers)
    stamps = {round(f.t, 6): f for f in frames}
    poses = msgs["/amcl_pose"]
    assert poses and all(m.header.frame_id == "map" for _, m in poses)
    assert all(ns == int(round(stamp_seconds(m.header.stamp) * 1e9)) for ns, m in poses)  # log time = header stamp
    assert all(round(stamp_seconds(m.header.stamp), 6) in stamps for _, m in poses)
    if storage != "mcap":
        return
    errors = []
    tf_map_odom = []
    for _, tf in msgs["/tf"]:
        for t in tf.transforms:
            if t.child_frame_id == "odom":
                assert t.header.frame_id == "map"
                tf_map_odom.append((stamp_seconds(t.header.stamp) - 1.0, pose_of(t.transform)))
            else:
                assert (t.header.frame_id, t.child_frame_id) == ("odom", "base_link")
    states = [m.data for _, m in msgs["/vlmgloc/state"]]
    assert states[0] == "searching" and "converged" in states
    for stamp, map_to_odom in tf_map_odom:
        f = stamps[round(stamp, 6)]
        base = se2_compose(map_to_odom, np.asarray(f.odom))
        errors.append(math.hypot(base[0] - f.gt[0], base[1] - f.gt[1]))
    second_half = errors[len(errors) // 2 :]
    assert len(second_half) > 20 and max(second_half) < 0.5
    last_pose = poses[-1][1]
    f = stamps[round(stamp_seconds(last_pose.header.stamp), 6)]
    assert math.hypot(last_pose.pose.pose.position.x - f.gt[0], last_pose.pose.pose.position.y - f.gt[1]) < 0.5
    assert msgs["/vlmgloc/scene_text"] and msgs["/particle_cloud"]


def test_bad_bags_are_clear_errors(lab_with_images: Path, tmp_path: Path, capsys):
    assert (
        main(
            [
                "localize-bag",
                str(tmp_path / "missing"),
                "--dataset",
                str(lab_with_images),
                "--out",
                str(tmp_path / "o1"),
            ]
        )
        == 1
    )
    assert "cannot read the bag" in " ".join(capsys.readouterr().err.split())
    frames = Dataset.open(lab_with_images).sequence("test_00").load()[:5]
    bag = write_input_bag(tmp_path / "in", frames, "mcap")
    assert (
        main(
            [
                "localize-bag",
                str(bag),
                "--dataset",
                str(lab_with_images),
                "--out",
                str(tmp_path / "o2"),
                "--scan-topic",
                "/front_scan",
            ]
        )
        == 1
    )
    err = " ".join(capsys.readouterr().err.split())
    assert "no scan topic '/front_scan'" in err and "/scan (sensor_msgs/msg/LaserScan)" in err
    (tmp_path / "o3").mkdir()
    assert main(["localize-bag", str(bag), "--dataset", str(lab_with_images), "--out", str(tmp_path / "o3")]) == 1
    assert "exists already" in " ".join(capsys.readouterr().err.split())


def test_input_topics_are_the_importers_bag_topics_detected_by_type_and_checked(lab_with_images: Path, tmp_path: Path):
    """One BagTopics for import-bag and localize-bag: None roles are detected by message type, the image can
    be switched off, and a named topic of another type than localize-bag reads is a clear error."""
    from rosbags.highlevel import AnyReader

    frames = Dataset.open(lab_with_images).sequence("test_00").load()[:3]
    bag = write_input_bag(tmp_path / "in", frames, "mcap", scan_topic="/front_scan")
    with AnyReader([bag]) as reader:
        detected = resolve_topics(reader, BagTopics(), bag)
        assert {role: [c.topic for c in cs] for role, cs in detected.items()} == {
            "scan": ["/front_scan"],
            "odom": ["/odom"],
            "image": [LOCALIZE_BAG_TOPICS.image],
        }
        assert resolve_topics(reader, BagTopics(scan="front_scan", odom="/odom", image="none"), bag)["image"] == []
        with pytest.raises(ImportDataError, match=r"odometry topic /front_scan \(sensor_msgs/msg/LaserScan\) is not"):
            resolve_topics(reader, BagTopics(scan="/front_scan", odom="/front_scan"), bag)
        with pytest.raises(ImportDataError, match="no scan topic '/scan'"):
            resolve_topics(reader, LOCALIZE_BAG_TOPICS, bag)


def test_a_malformed_scan_in_a_bag_is_one_logged_skip(lab_with_images: Path, tmp_path: Path, caplog, capsys):
    """A LaserScan with angle_increment 0 is skipped with the line the live node logs (test_ros1 checks the
    node), counted, and the run goes on."""
    frames = Dataset.open(lab_with_images).sequence("test_00").load()[:6]
    broken = frames[2].scan.model_copy(update={"angle_increment": 0.0})  # model_copy does not validate
    frames[2] = frames[2].model_copy(update={"scan": broken})
    bag = write_input_bag(tmp_path / "in", frames, "mcap")
    with caplog.at_level("WARNING"):
        assert main(["localize-bag", str(bag), "--dataset", str(lab_with_images), "--out", str(tmp_path / "o")]) == 0
    expected = bad_scan_line(frames[2].t, ValueError("laser scan has angle_increment 0.0"))
    assert [r.getMessage() for r in caplog.records if "cannot be read" in r.getMessage()] == [f"{bag}: {expected}"]
    assert "6 scans (1 skipped)" in " ".join(capsys.readouterr().err.split())


def test_localize_bag_records_the_foxglove_view(lab_with_images: Path, tmp_path: Path):
    mcap_reader = pytest.importorskip("mcap.reader")
    pytest.importorskip("foxglove")
    from vlmgloc.viz.foxglove_live import TOPICS

    frames = Dataset.open(lab_with_images).sequence("test_00").load()[:60]
    bag = write_input_bag(tmp_path / "in", frames, "mcap")
    view = tmp_path / "view.mcap"
    assert (
        main(
            [
                "localize-bag",
                str(bag),
                "--dataset",
                str(lab_with_images),
                "--out",
                str(tmp_path / "out"),
                "--record",
                str(view),
            ]
        )
        == 0
    )
    counts: dict[str, int] = {}
    times = []
    with view.open("rb") as handle:
        for _, channel, msg in mcap_reader.make_reader(handle).iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            times.append(msg.log_time)
    assert set(counts) == set(TOPICS) - {"/ground_truth"}  # a bag has no ground truth
    assert counts["/particles"] == 60 and counts["/camera/image"] == 60 and counts["/vlm"] >= 1
    assert times == sorted(times) and times[0] == int(round(frames[0].t * 1e9))


def test_frames_come_from_the_bag_and_topic_names_from_the_parameters(lab_with_images: Path, tmp_path: Path, caplog):
    """A bag whose odometry is odom -> base_footprint: written as base_footprint whatever the parameters
    say (a disagreeing explicit base_frame_id is warned about); pose and cloud topics renamed."""
    frames = Dataset.open(lab_with_images).sequence("test_00").load()[:40]
    bag = write_input_bag(tmp_path / "in", frames, "mcap", base_frame="base_footprint")
    params = tmp_path / "node.yaml"
    params.write_text("base_frame_id: base_link\npose_topic: /robot/amcl_pose\nparticle_cloud_topic: cloud\n")
    out = tmp_path / "out"
    with caplog.at_level("WARNING"):
        code = main(
            ["localize-bag", str(bag), "--dataset", str(lab_with_images), "--out", str(out), "--params", str(params)]
        )
    assert code == 0
    assert "base_frame_id 'base_footprint'" in caplog.text and "'base_link'" in caplog.text
    types, _, msgs = read_output(out)
    assert "/robot/amcl_pose" in types and "/cloud" in types and "/amcl_pose" not in types
    edges = {(t.header.frame_id, t.child_frame_id) for _, tf in msgs["/tf"] for t in tf.transforms}
    assert ("odom", "base_footprint") in edges and ("odom", "base_link") not in edges

    params.write_text("base_frame_id: base_footprint\n")  # agreeing: no warning, same frames
    caplog.clear()
    with caplog.at_level("WARNING"):
        code = main(
            [
                "localize-bag",
                str(bag),
                "--dataset",
                str(lab_with_images),
                "--out",
                str(tmp_path / "o2"),
                "--params",
                str(params),
            ]
        )
    assert code == 0 and "base_frame_id" not in caplog.text
    _, _, msgs = read_output(tmp_path / "o2")
    assert ("odom", "base_footprint") in {
        (t.header.frame_id, t.child_frame_id) for _, m in msgs["/tf"] for t in m.transforms
    }


def test_replay_on_images_the_dataset_never_saw_fails_loudly(
    lab_with_images: Path, tiny_lab_dataset: Path, tmp_path: Path, capsys
):
    frames = Dataset.open(lab_with_images).sequence("test_00").load()[:30]
    unseen = write_input_bag(tmp_path / "in", frames, "mcap", first_index=5000)  # images not in the dataset
    out = tmp_path / "out"
    assert main(["localize-bag", str(unseen), "--dataset", str(lab_with_images), "--out", str(out)]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "--vlm replay: VLM answers come from the" in err  # said at the start
    assert "warning: --vlm replay answered none of the" in err  # and while it lasts
    assert "answered none of the bag's" in err and "--vlm openai" in err and "--vlm none" in err
    assert (out / "out.mcap").is_file()  # what was written is kept
    assert (
        main(
            [
                "localize-bag",
                str(unseen),
                "--dataset",
                str(lab_with_images),
                "--out",
                str(tmp_path / "o2"),
                "--vlm",
                "none",
            ]
        )
        == 0
    )  # saying so is fine
    # a dataset with no stored image: nothing can answer, refused before the bag is read
    assert main(["localize-bag", str(unseen), "--dataset", str(tiny_lab_dataset), "--out", str(tmp_path / "o3")]) == 1
    assert "holds no annotated image" in " ".join(capsys.readouterr().err.split())
    assert not (tmp_path / "o3").exists()
