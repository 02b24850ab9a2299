"""import-bag on user-style bags written with rosbags' writers: appending, topic detection, rate-aware sync,
clock skew, extrinsics, depth-only robots, ground truth from a topic or tf, MCAP with zstd chunks; ROS 1 and
ROS 2 round trips of every field, and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml
from PIL import Image

pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode  # noqa: E402

from tests.data.rosbag.bags import (  # noqa: E402
    CAMERA_TOPICS,
    CX,
    CY,
    FX,
    FY,
    HEIGHT,
    LIDAR_X,
    T0,
    WIDTH,
    Msgs,
    camera_bag_items,
    check_camera_dataset,
    scan_msg,
    tiny_map,
    true_pose,
    turtlebot_items,
    write_bag,
)
from vlmgloc.cli import main  # noqa: E402
from vlmgloc.data import Dataset, validate_dataset, write_tum  # noqa: E402
from vlmgloc.data.depth import load_depth_image  # noqa: E402
from vlmgloc.data.rosbag import BagImportOptions, BagTopics, CloudSlice, import_bag  # noqa: E402
from vlmgloc.errors import ImportDataError  # noqa: E402
from vlmgloc.geometry import se2_compose, se2_relative  # noqa: E402
from vlmgloc.maps import OccupancyMap, save_map  # noqa: E402


def test_no_topic_flags_detects_everything_and_reads_extrinsics(tmp_path):
    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "tb.bag", m, turtlebot_items(m))
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds")
    assert summary.topics == {
        "image": "/camera/image_raw/compressed",
        "camera_info": "/camera/camera_info",
        "odom": "/odom",
        "scan": "/scan",
    }
    assert set(summary.detected) == set(summary.topics)
    assert summary.kind == "mapping" and "no mapping sequence yet" in summary.kind_reason
    # 10 Hz camera, 5 Hz lidar: each image takes the nearest scan within half the lidar's 0.2 s period
    assert summary.tolerances["scan"] == pytest.approx(0.1, abs=1e-6)
    assert summary.written == summary.candidates == 30 and not summary.dropped
    assert summary.rates_hz["image"] == pytest.approx(10.0) and summary.rates_hz["scan"] == pytest.approx(5.0)
    ds = Dataset.open(tmp_path / "ds")
    ext = ds.info.extrinsics
    assert ext.base_frame == "base_link"
    assert (ext.laser.x, ext.laser.y, ext.laser.z, ext.laser.yaw, ext.laser.frame) == pytest.approx(
        (LIDAR_X, 0.0, 0.0, 0.0, "laser")
    )
    cam = ext.camera
    assert (cam.x, cam.y, cam.z, cam.yaw, cam.roll, cam.pitch) == pytest.approx(
        (0.05, 0.0, 0.3, 0.1, 0.0, 0.0), abs=1e-6
    )
    assert cam.frame == "camera_optical_frame"
    raw = yaml.safe_load((tmp_path / "ds" / "dataset.yaml").read_text())
    assert raw["extrinsics"]["laser"]["x"] == pytest.approx(LIDAR_X)
    frames = ds.mapping_sequences()[0].load()
    scan_times = T0 + 0.033 + 0.2 * np.arange(15)
    for f in frames:
        t_scan = scan_times[np.argmin(np.abs(scan_times - f.t))]
        assert abs(t_scan - f.t) <= 0.1 + 1e-9
        motion = se2_relative(np.array(true_pose(f.t)), np.array(true_pose(t_scan)))
        expected = se2_compose(motion, np.array([LIDAR_X, 0.0, 0.0]))
        np.testing.assert_allclose(f.scan.mount, expected, atol=1e-6)
        np.testing.assert_allclose(f.odom[:2], true_pose(f.t)[:2], atol=1e-6)
    assert any("laser 'laser' at x +0.100" in line for line in summary.lines())


def test_fixed_tolerance_drops_what_rate_aware_pairing_keeps(tmp_path):
    """The old 50 ms default lost every other frame of a 10 Hz camera with a 5 Hz lidar; every drop is counted."""
    m = Msgs(ros1=False)
    bag = write_bag(tmp_path / "rates", m, turtlebot_items(m, scan_jitter=0.01, seed=2))
    rate_aware = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "a")
    fixed = import_bag(
        [bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "b", options=BagImportOptions(sync_tolerance_s=0.05, every=2)
    )
    assert rate_aware.written == 30 and not rate_aware.dropped
    assert fixed.dropped["no scan within 0.050 s"] >= 10
    assert fixed.written + sum(fixed.dropped.values()) == fixed.candidates == 30
    assert fixed.dropped["left out by --every 2"] > 0


def test_second_import_appends_and_a_clash_needs_replace(tmp_path):
    m = Msgs(ros1=True)
    map_yaml = tiny_map(tmp_path / "map.yaml")
    first = write_bag(tmp_path / "first.bag", m, turtlebot_items(m, seconds=1.0))
    second = write_bag(tmp_path / "second.bag", m, turtlebot_items(m, seconds=2.0))
    out = tmp_path / "ds"
    import_bag([first], map_yaml, out)
    summary = import_bag([second], None, out)  # the dataset's own map is used
    assert summary.kind == "test" and summary.action == "appended to"
    ds = Dataset.open(out)
    assert ds.mapping_names == ["first"] and ds.test_names == ["second"]
    assert len(ds.sequence("first").load()) == 10 and len(ds.sequence("second").load()) == 20
    assert set(ds.info.source["sequences"]) == {"first", "second"}
    assert validate_dataset(out).ok
    before = (out / "dataset.yaml").read_text()
    with pytest.raises(ImportDataError, match="already has a sequence 'first'.*--replace"):
        import_bag([second], None, out, options=BagImportOptions(sequence="first"))
    assert (out / "dataset.yaml").read_text() == before and len(ds.sequence("first").load()) == 10
    info = yaml.safe_load((out / "dataset.yaml").read_text())
    info["events"] = {"first": [{"t": T0 + 0.5, "kind": "kidnap"}], "second": [{"t": T0 + 1.0, "kind": "kidnap"}]}
    (out / "dataset.yaml").write_text(yaml.safe_dump(info))
    replaced = import_bag([second], None, out, options=BagImportOptions(sequence="first", replace=True))
    assert set(Dataset.open(out).info.events) == {"second"}  # the replaced recording's events are gone
    assert replaced.action == "sequence replaced" and replaced.kind == "test"
    ds = Dataset.open(out)
    assert ds.mapping_names == [] and ds.test_names == ["second", "first"]
    assert len(ds.sequence("first").load()) == 20 and validate_dataset(out).ok
    assert not list((out / "sequences").glob(".*"))  # no staging leftovers
    grid = np.zeros((40, 60), np.int8)
    grid[10, 10] = 100
    other = save_map(OccupancyMap.from_array(grid, 0.1), tmp_path / "other.yaml")
    with pytest.raises(ImportDataError, match="differs from the dataset's"):
        import_bag([second], other, out, options=BagImportOptions(sequence="third"))
    with pytest.raises(ImportDataError, match="--map is required to create a new dataset"):
        import_bag([second], None, tmp_path / "fresh")


def test_camera_clock_skew_is_warned_and_corrected(tmp_path, caplog):
    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "skew.bag", m, turtlebot_items(m, camera_skew=0.3))
    topic = "/camera/image_raw/compressed"
    skewed = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "a")
    assert len(skewed.clock) == 1 and f"'{topic}' header stamps are 0.29 s later" in skewed.clock[0]
    assert f"--time-offset {topic}=-0.29" in skewed.clock[0]
    assert "clock" in caplog.text
    fixed = import_bag(
        [bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "b", options=BagImportOptions(time_offsets={topic: -0.3})
    )
    assert fixed.clock == [f"clock: '{topic}' stamps shifted by -0.300 s (--time-offset)"]
    frames = Dataset.open(tmp_path / "b").mapping_sequences()[0].load()
    assert frames[0].t == pytest.approx(T0, abs=1e-6)
    for f in frames:
        np.testing.assert_allclose(f.odom[:2], true_pose(f.t)[:2], atol=1e-6)


def test_ambiguous_topics_list_the_candidates_and_camera_size_is_checked(tmp_path):
    m = Msgs(ros1=True)
    items = turtlebot_items(m, seconds=1.0)
    items += [("/scan2", "sensor_msgs/msg/LaserScan", T0 + 0.1 * i, scan_msg(m, T0 + 0.1 * i)) for i in range(3)]
    bag = write_bag(tmp_path / "two.bag", m, items)
    map_yaml = tiny_map(tmp_path / "map.yaml")
    with pytest.raises(
        ImportDataError,
        match=r"several topics could be the laser scan: /scan, /scan2; choose one "
        r"with --scan-topic",
    ):
        import_bag([bag], map_yaml, tmp_path / "a")
    assert import_bag([bag], map_yaml, tmp_path / "b", BagTopics(scan="/scan2")).topics["scan"] == "/scan2"
    wrong = [item for item in turtlebot_items(m, seconds=1.0) if item[0] != "/camera/camera_info"]
    for i in range(2):
        info = m.camera_info(T0 + 0.1 * i)
        info.width, info.height = 2 * WIDTH, 2 * HEIGHT
        wrong.append(("/camera/camera_info", "sensor_msgs/msg/CameraInfo", T0 + 0.1 * i, info))
    bag = write_bag(tmp_path / "size.bag", m, wrong)
    with pytest.raises(
        ImportDataError,
        match=rf"10 images on '/camera/image_raw/compressed' are {WIDTH}x{HEIGHT}, "
        rf"but camera info '/camera/camera_info' says {2 * WIDTH}x{2 * HEIGHT}",
    ):
        import_bag([bag], map_yaml, tmp_path / "c")
    assert not (tmp_path / "c" / "dataset.yaml").exists()


def test_ground_truth_from_a_pose_topic_and_from_tf(tmp_path):
    m = Msgs(ros1=False)
    items = turtlebot_items(m, seconds=1.0)
    offset = np.array([2.0, -1.0, 0.5])  # map -> odom

    def in_map(t):
        return se2_compose(offset, np.array(true_pose(t)))

    for k in range(12):  # a 10 Hz reference localizer, and map -> odom on /tf with odom -> base_link
        t = T0 - 0.05 + 0.1 * k
        x, y, yaw = in_map(t)
        header = m.header(t, "map")
        items.append(
            (
                "/ground_truth",
                "geometry_msgs/msg/PoseStamped",
                t,
                m.T["geometry_msgs/msg/PoseStamped"](header=header, pose=m.pose(x, y, yaw)),
            )
        )
        items.append(
            (
                "/tf",
                "tf2_msgs/msg/TFMessage",
                t,
                m.tf([m.transform(t, "map", "odom", *offset), m.transform(t, "odom", "base_link", *true_pose(t))]),
            )
        )
    bag = write_bag(tmp_path / "gt", m, items)
    map_yaml = tiny_map(tmp_path / "map.yaml")
    by_topic = import_bag([bag], map_yaml, tmp_path / "a", BagTopics(gt="/ground_truth"))
    by_tf = import_bag([bag], map_yaml, tmp_path / "b", options=BagImportOptions(gt_frames=("map", "base_link")))
    for root, summary in ((tmp_path / "a", by_topic), (tmp_path / "b", by_tf)):
        assert summary.written == 10
        for f in Dataset.open(root).mapping_sequences()[0].load():
            expected = in_map(f.t)
            np.testing.assert_allclose(f.gt[:2], expected[:2], atol=2e-3)  # linear interpolation of an arc
            assert math.remainder(f.gt[2] - expected[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-3)
    with pytest.raises(ImportDataError, match="tf has no chain from 'world' to 'base_link'"):
        import_bag([bag], map_yaml, tmp_path / "c", options=BagImportOptions(gt_frames=("world", "base_link")))
    with pytest.raises(ImportDataError, match="one ground-truth source"):
        import_bag(
            [bag],
            map_yaml,
            tmp_path / "d",
            BagTopics(gt="/ground_truth"),
            BagImportOptions(gt_frames=("map", "base_link")),
        )


def test_depth_only_robot_gets_a_scan_from_depth_in_an_mcap_bag_with_zstd_chunks(tmp_path):
    """No LaserScan: the depth camera (0.05 m ahead, 0.3 m up, looking at a wall 2 m ahead) makes the scan."""
    m = Msgs(ros1=False)
    items = [
        item for item in turtlebot_items(m, seconds=1.0) if item[0] in ("/odom", "/tf_static", "/camera/camera_info")
    ]
    for i in range(10):
        t = T0 + 0.1 * i
        depth = np.full((HEIGHT, WIDTH), 2000, dtype=np.uint16)
        msg = m.image(t, depth, "16UC1")
        msg.header.frame_id = "camera_optical_frame"
        items.append(("/camera/depth/image_raw", "sensor_msgs/msg/Image", t, msg))
    path = tmp_path / "depth_only"
    writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connections = {}
        for topic, msgtype, t, message in sorted(items, key=lambda item: item[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=m.store)
            writer.write(connections[topic], int(round(t * 1e9)), m.store.serialize_cdr(message, msgtype))
    assert b"zstd" in next(path.glob("*.mcap")).read_bytes()
    summary = import_bag([path], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds")
    assert summary.topics == {"depth": "/camera/depth/image_raw", "camera_info": "/camera/camera_info", "odom": "/odom"}
    assert summary.reference == "depth" and summary.written == 10
    ds = Dataset.open(tmp_path / "ds")
    assert validate_dataset(tmp_path / "ds").ok
    assert ds.info.extrinsics.camera.z == pytest.approx(0.3) and ds.info.extrinsics.laser is None
    for f in ds.mapping_sequences()[0].load():
        assert f.depth is not None and f.image is None
        np.testing.assert_allclose(f.scan.mount, [0.05, 0.0, 0.1], atol=1e-6)
        ranges, angles = f.scan.ranges_array(), f.scan.angles()
        assert np.isfinite(ranges).all()
        centre = np.argmin(np.abs(angles))
        assert ranges[centre] == pytest.approx(2.0, rel=0.01)
        assert np.all(ranges >= 2.0 - 1e-9) and np.all(ranges <= 2.0 / math.cos(abs(angles).max()) + 1e-6)
    assert FX and FY and CX and CY  # the intrinsics the depth was back-projected with (CameraInfo of the bag)


def test_cli_import_bag_appends_with_flags(tmp_path, capsys):
    from vlmgloc.cli import main

    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "tb.bag", m, turtlebot_items(m, seconds=1.0))
    map_yaml = str(tiny_map(tmp_path / "map.yaml"))
    out = str(tmp_path / "ds")
    assert (
        main(["import-bag", str(bag), "--map", map_yaml, "--out", out, "--domain", "grocery", "--max-range", "4"]) == 0
    )
    captured = capsys.readouterr()
    text = captured.out
    assert "10 of 10 image frames written to mapping sequence 'tb'" in text and "(detected)" in text
    warning = "mapping sequence 'tb' has no ground-truth pose"
    assert warning in " ".join(captured.err.split()) and "--gt-frames map:base_link" in captured.err
    assert main(["validate", out]) == 0  # valid, but said loudly that it cannot be mapped
    captured = capsys.readouterr()
    assert "dataset is valid" in captured.out and warning in " ".join(captured.err.split())
    assert main(["import-bag", str(bag), "--out", out, "--sequence", "again", "--time-offset", "/scan=0.01"]) == 0
    assert "kind test: the dataset already has a mapping sequence" in capsys.readouterr().out
    ds = Dataset.open(out)
    assert ds.domain == "grocery" and ds.camera.max_range_m == 4.0 and ds.test_names == ["again"]
    assert main(["import-bag", str(bag), "--out", out, "--time-offset", "/scan"]) == 1
    assert "--time-offset wants TOPIC=SECONDS" in capsys.readouterr().err
    assert main(["import-bag", str(bag), "--out", out]) == 1
    assert "already has a sequence 'tb'" in capsys.readouterr().err
    assert main(["import-bag", str(bag), "--out", out, "--sequence", "x", "--max-range", "6"]) == 1
    assert "differs from the dataset's camera.max_range_m 4" in capsys.readouterr().err


def test_upside_down_lidar_is_mirrored_and_a_failed_import_leaves_nothing(tmp_path):
    m = Msgs(ros1=True)
    items = [item for item in turtlebot_items(m, seconds=1.0) if item[0] not in ("/tf_static", "/scan")]
    flipped = m.transform(T0 - 0.5, "base_link", "laser", LIDAR_X, 0.0, 0.0)
    flipped.transform.rotation = m.T["geometry_msgs/msg/Quaternion"](x=1.0, y=0.0, z=0.0, w=0.0)  # roll = pi
    items.append(("/tf_static", "tf2_msgs/msg/TFMessage", T0 - 0.5, m.tf([flipped])))
    for i in range(10):
        t = T0 + 0.1 * i
        items.append(("/scan", "sensor_msgs/msg/LaserScan", t, scan_msg(m, t, ranges=(1.0, 2.0, 3.0, 4.0, 5.0))))
    bag = write_bag(tmp_path / "flip.bag", m, items)
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds")
    assert any("upside down: scan mirrored" in note for note in summary.extrinsics)
    for f in Dataset.open(tmp_path / "ds").mapping_sequences()[0].load():
        # seen from above, the beam the sensor calls +1 rad (5 m) points to the robot's right (-1 rad)
        assert f.scan.angle_min == pytest.approx(-1.0) and f.scan.ranges == pytest.approx([5.0, 4.0, 3.0, 2.0, 1.0])
        assert f.scan.mount == pytest.approx([LIDAR_X, 0.0, 0.0], abs=1e-9)
    with pytest.raises(ImportDataError, match="no frame could be synchronized"):
        import_bag(
            [bag],
            tiny_map(tmp_path / "map.yaml"),
            tmp_path / "new",
            BagTopics(scan="/scan"),
            BagImportOptions(sync_tolerance_s=0.0, time_offsets={"/scan": 0.05}),
        )
    assert not (tmp_path / "new").exists()


def test_appending_to_a_dataset_from_another_tool_keeps_its_provenance(tmp_path):
    from vlmgloc.data import DatasetWriter

    m = Msgs(ros1=True)
    camera = {"hfov_deg": 56.0, "width": WIDTH, "height": HEIGHT, "fx": FX, "fy": FY, "cx": CX, "cy": CY}
    occupancy = Dataset.open(
        import_bag(
            [write_bag(tmp_path / "x.bag", m, turtlebot_items(m, seconds=0.5))],
            tiny_map(tmp_path / "map.yaml"),
            tmp_path / "scratch",
        ).dataset.root
    ).map
    writer = DatasetWriter(tmp_path / "ds", "hand", "lab", camera, occupancy, extra={"source": "recorded by hand"})
    writer.write_sequence("walk", [{"t": 0.0, "odom": [0, 0, 0], "gt": [1, 1, 0]}], kind="mapping")
    writer.close()
    summary = import_bag([write_bag(tmp_path / "tb.bag", m, turtlebot_items(m, seconds=1.0))], None, tmp_path / "ds")
    assert summary.kind == "test"
    info = Dataset.open(tmp_path / "ds").info
    assert info.source["description"] == "recorded by hand" and set(info.source["sequences"]) == {"tb"}
    assert info.sequences.mapping == ["walk"] and info.sequences.test == ["tb"]


# ------------------------------------------------------------------ round trips of every field, bad input


def test_ros1_bag_round_trip_every_field(tmp_path):
    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "run.bag", m, camera_bag_items(m))
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds", CAMERA_TOPICS)
    assert summary.written == 10 and summary.candidates == 10 and not summary.dropped
    assert summary.sequence == "run"
    check_camera_dataset(tmp_path / "ds", 10, "run")


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_ros2_bag_round_trip_every_field(tmp_path, storage):
    m = Msgs(ros1=False)
    bag = write_bag(tmp_path / "run2", m, camera_bag_items(m), storage=storage)
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds", CAMERA_TOPICS)
    assert summary.written == 10
    check_camera_dataset(tmp_path / "ds", 10, "run2")


def test_ros2_tf_chain_raw_images_float_depth_point_cloud_and_gt(tmp_path):
    m = Msgs(ros1=False)
    items = [
        (
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            T0 - 1.0,
            m.tf([m.transform(T0 - 1.0, "base_footprint", "base_link", 0.2, 0.0, math.pi / 2)]),
        )
    ]
    for k in range(40):
        t = T0 - 0.1 + 0.05 * k
        x, y, yaw = true_pose(t)
        items.append(("/tf", "tf2_msgs/msg/TFMessage", t, m.tf([m.transform(t, "odom", "base_footprint", x, y, yaw)])))
    rgb = np.random.default_rng(1).integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    cloud = np.array([[2.0, 0.0, 0.0], [3.0, 0.0, 0.05], [0.0, 1.5, -0.05], [0.0, -1.0, 0.5], [-4.0, 0.0, 0.0]])
    for i in range(5):
        t = T0 + 0.3 * i
        bgr = rgb[..., ::-1]
        items.append(("/image_raw", "sensor_msgs/msg/Image", t, m.image(t, bgr, "bgr8", step_pad=4)))
        depth = np.full((HEIGHT, WIDTH), 2.0 + i, np.float32)
        depth[0, 0] = np.nan
        items.append(("/depth", "sensor_msgs/msg/Image", t, m.image(t, depth, "32FC1", bigendian=True)))
        items.append(("/points", "sensor_msgs/msg/PointCloud2", t + 0.01, m.cloud(t + 0.01, cloud)))
        items.append(("/info", "sensor_msgs/msg/CameraInfo", t, m.camera_info(t)))
    bag = write_bag(tmp_path / "tfbag", m, items)
    gt_t = T0 + np.arange(0.0, 0.95, 0.1)
    write_tum(tmp_path / "gt.tum", gt_t, np.column_stack([gt_t - T0, np.zeros(len(gt_t)), np.full(len(gt_t), 0.5)]))
    topics = BagTopics(
        image="/image_raw",
        depth="/depth",
        camera_info="/info",
        odom="/tf",
        pointcloud="/points",
        odom_frame="odom",
        base_frame="base_link",
    )
    summary = import_bag(
        [bag],
        tiny_map(tmp_path / "map.yaml"),
        tmp_path / "ds",
        topics,
        BagImportOptions(cloud=CloudSlice(z_band_m=0.1, beams=8), kind="mapping"),
        gt_tum=tmp_path / "gt.tum",
    )
    assert summary.written == 5
    assert summary.without_gt == 1 and not summary.dropped
    assert "ground truth from the TUM file: 4 frames, 1 outside it (written without gt)" in summary.lines()
    ds = Dataset.open(tmp_path / "ds")
    assert ds.mapping_names == ["tfbag"]
    seq = ds.mapping_sequences()[0]
    frames = seq.load()
    for i, f in enumerate(frames):
        t = T0 + 0.3 * i
        x, y, yaw = true_pose(t)
        expected = (x + 0.2 * math.cos(yaw), y + 0.2 * math.sin(yaw), yaw + math.pi / 2)  # odom->footprint->base_link
        np.testing.assert_allclose(f.odom[:2], expected[:2], atol=1e-6)
        assert math.remainder(f.odom[2] - expected[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
        if i < 4:
            assert f.gt == pytest.approx((0.3 * i, 0.0, 0.5), abs=1e-6)
        else:
            assert f.gt is None
        assert f.image.endswith(".png")
        np.testing.assert_array_equal(np.asarray(Image.open(seq.folder / f.image)), rgb)
        depth = load_depth_image(seq.folder / f.depth)
        assert np.isnan(depth[0, 0]) and np.nanmedian(depth) == pytest.approx(2.0 + i)
        scan = f.scan
        assert len(scan.ranges) == 8 and scan.angle_increment == pytest.approx(math.pi / 4)
        angles = scan.angles()
        ranges = scan.ranges_array()
        assert ranges[np.argmin(np.abs(angles - math.pi / 8))] == pytest.approx(2.0)  # min of the two ahead
        assert ranges[np.argmin(np.abs(angles - 5 * math.pi / 8))] == pytest.approx(1.5)
        assert ranges[np.argmin(np.abs(angles + 7 * math.pi / 8))] == pytest.approx(4.0)
        assert np.isnan(ranges).sum() == 5  # the point at z = 0.5 is outside the slice


def test_laser_only_bag_uses_scans_as_reference_and_every_n(tmp_path):
    m = Msgs(ros1=True)
    items = [item for item in camera_bag_items(m) if item[0] in ("/odom", "/scan")]
    bag = write_bag(tmp_path / "laser.bag", m, items)
    summary = import_bag(
        [bag],
        tiny_map(tmp_path / "map.yaml"),
        tmp_path / "ds",
        BagTopics(odom="/odom", scan="/scan"),
        BagImportOptions(every=3, sequence="walk"),
    )
    assert summary.reference == "scan" and summary.written == 4
    frames = Dataset.open(tmp_path / "ds").sequence("walk").load()
    assert [f.t for f in frames] == pytest.approx([T0 - 0.02 + 0.6 * k for k in range(4)], abs=1e-6)
    assert all(f.image is None for f in frames)


def test_unsynchronized_frames_and_gaps_are_dropped_and_warned(tmp_path, caplog):
    m = Msgs(ros1=True)
    items = [item for item in camera_bag_items(m) if not (item[0] == "/scan" and abs(item[2] - (T0 + 0.38)) < 1e-6)]
    items = [item for item in items if not (item[0] == "/odom" and T0 + 0.9 < item[2] < T0 + 1.5)]
    bag = write_bag(tmp_path / "gappy.bag", m, items)
    summary = import_bag(
        [bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds", CAMERA_TOPICS, BagImportOptions(max_gap_s=0.5)
    )
    assert summary.dropped["no scan within 0.100 s"] == 1  # half the 5 Hz period
    assert summary.dropped["no odometry at that time"] == 3  # t0 + 1.0, 1.2, 1.4 fall in the gap
    assert summary.written == 6
    assert summary.gaps == ["odometry stream has a 0.60 s gap after t = 1700000000.900 s"]
    assert "gap" in caplog.text


def test_missing_topics_wrong_types_and_bad_bags_are_clear_errors(tmp_path):
    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "run.bag", m, camera_bag_items(m, n=2))
    map_yaml = tiny_map(tmp_path / "map.yaml")
    with pytest.raises(
        ImportDataError,
        match=r"run.bag: topic '/nope' .* not in the bag; it has: /camera/depth "
        r"\(sensor_msgs/msg/Image, 2 msgs\)",
    ):
        import_bag([bag], map_yaml, tmp_path / "a", BagTopics(odom="/nope", scan="/scan"))
    with pytest.raises(ImportDataError, match="'/scan' has type sensor_msgs/LaserScan, but image needs"):
        import_bag([bag], map_yaml, tmp_path / "b", BagTopics(odom="/odom", image="/scan", camera_info="/camera/info"))
    with pytest.raises(ImportDataError, match="camera-info-topic"):
        import_bag(
            [bag],
            map_yaml,
            tmp_path / "c",
            BagTopics(odom="/odom", image="/camera/image/compressed", camera_info="none"),
        )
    no_odom = write_bag(tmp_path / "no_odom.bag", m, [i for i in camera_bag_items(m, n=2) if i[0] != "/odom"])
    with pytest.raises(ImportDataError, match="no_odom.bag: no odometry: the bag has no nav_msgs/Odometry topic"):
        import_bag([no_odom], map_yaml, tmp_path / "d")
    with pytest.raises(ImportDataError, match="bag not found"):
        import_bag([tmp_path / "none.bag"], map_yaml, tmp_path / "e", BagTopics(odom="/odom", scan="/scan"))
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(ImportDataError, match="junk.bag: cannot open bag"):
        import_bag([junk], map_yaml, tmp_path / "f", BagTopics(odom="/odom", scan="/scan"))
    empty = write_bag(tmp_path / "empty.bag", m, [])
    with pytest.raises(ImportDataError, match="empty.bag: bag is empty"):
        import_bag([empty], map_yaml, tmp_path / "g", BagTopics(odom="/odom", scan="/scan"))


def test_unsupported_encodings_name_the_bag_and_topic(tmp_path):
    m = Msgs(ros1=True)
    items = [item for item in camera_bag_items(m, n=2) if item[0] != "/camera/image/compressed"]
    for i in range(2):
        t = T0 + 0.2 * i
        items.append(("/yuv", "sensor_msgs/msg/Image", t, m.image(t, np.zeros((HEIGHT, WIDTH, 2), np.uint8), "yuv422")))
        items.append(("/tiff", "sensor_msgs/msg/CompressedImage", t, m.compressed(t, b"II*\x00" + bytes(20), "tiff")))
    bag = write_bag(tmp_path / "enc.bag", m, items)
    map_yaml = tiny_map(tmp_path / "map.yaml")
    topics = dict(odom="/odom", camera_info="/camera/info")
    with pytest.raises(ImportDataError, match=r"enc.bag: topic '/yuv': unsupported image encoding 'yuv422'"):
        import_bag([bag], map_yaml, tmp_path / "a", BagTopics(image="/yuv", **topics))
    with pytest.raises(ImportDataError, match="neither JPEG nor PNG"):
        import_bag([bag], map_yaml, tmp_path / "b", BagTopics(image="/tiff", **topics))
    with pytest.raises(ImportDataError, match="unsupported depth encoding 'yuv422'"):
        import_bag([bag], map_yaml, tmp_path / "c", BagTopics(scan="/scan", depth="/yuv", odom="/odom", image="none"))
    assert not (tmp_path / "c").exists()  # checked before anything is written


def test_cli_import_bag(tmp_path, capsys):
    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "run.bag", m, camera_bag_items(m, n=4))
    args = [
        "import-bag",
        str(bag),
        "--map",
        str(tiny_map(tmp_path / "map.yaml")),
        "--out",
        str(tmp_path / "ds"),
        "--image-topic",
        "/camera/image/compressed",
        "--depth-topic",
        "/camera/depth",
        "--camera-info-topic",
        "/camera/info",
        "--odom-topic",
        "/odom",
        "--scan-topic",
        "/scan",
        "--sync-tolerance",
        "0.03",
        "--every",
        "2",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "2 of 4 image frames written" in out and "fx 30.0" in out
    lines = (tmp_path / "ds" / "sequences" / "run" / "frames.jsonl").read_text().splitlines()
    assert [json.loads(line)["image"] for line in lines] == ["images/000000.jpg", "images/000001.jpg"]
    assert main(args[:-4] + ["--out", str(tmp_path / "x"), "--odom-topic", "/missing"]) == 1
    assert "not in the bag" in capsys.readouterr().err
