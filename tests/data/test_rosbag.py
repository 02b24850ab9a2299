"""ROS bags: small ROS1 and ROS2 bags written with rosbags' writers (real serialized messages) are
imported back and every field is checked; the pure decoders and time alignment; bad input."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from vlmgloc.cli import main  # noqa: E402
from vlmgloc.data import Dataset, validate_dataset, write_tum  # noqa: E402
from vlmgloc.data.depth import box_depth, load_depth_image  # noqa: E402
from vlmgloc.data.rosbag import (  # noqa: E402
    BagImportOptions,
    BagTopics,
    CloudSlice,
    decode_depth,
    decode_image,
    import_bag,
    interpolate_poses,
    nearest_within,
    pointcloud_to_scan,
)
from vlmgloc.errors import ImportDataError  # noqa: E402
from vlmgloc.geometry import se2_relative, yaw_to_quaternion  # noqa: E402
from vlmgloc.maps import OccupancyMap, save_map  # noqa: E402

T0 = 1_700_000_000.0
WIDTH, HEIGHT = 32, 24
FX, FY, CX, CY = 30.0, 31.0, 15.5, 11.5


def true_pose(t: float) -> tuple[float, float, float]:
    """The robot drives along x at 0.5 m/s and turns at 0.2 rad/s (odometry frame)."""
    s = t - T0
    return 1.0 + 0.5 * s, -0.5 + 0.1 * s, math.atan2(math.sin(0.2 * s + 3.0), math.cos(0.2 * s + 3.0))


class Msgs:
    """Builds messages for one typestore (ROS1 noetic or ROS2 humble)."""

    def __init__(self, ros1: bool):
        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types

    def header(self, t: float, frame: str = "base_link"):
        sec = int(math.floor(t))
        stamp = self.T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(self, x, y, yaw):
        q = yaw_to_quaternion(yaw)
        point = self.T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
        quat = self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        return self.T["geometry_msgs/msg/Pose"](position=point, orientation=quat)

    def odometry(self, t):
        cov = np.zeros(36)
        pose = self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(*true_pose(t)), covariance=cov)
        zero = self.T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = self.T["geometry_msgs/msg/TwistWithCovariance"](
            twist=self.T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov)
        return self.T["nav_msgs/msg/Odometry"](header=self.header(t, "odom"), child_frame_id="base_link", pose=pose, twist=twist)

    def transform(self, t, parent, child, x, y, yaw):
        q = yaw_to_quaternion(yaw)
        tr = self.T["geometry_msgs/msg/Transform"](
            translation=self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
            rotation=self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
        return self.T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child, transform=tr)

    def tf(self, transforms):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def scan(self, t, ranges):
        return self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(t, "laser"), angle_min=-1.0, angle_max=1.0, angle_increment=0.5, time_increment=0.0,
            scan_time=0.1, range_min=0.1, range_max=10.0, ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32))

    def compressed(self, t, data: bytes, fmt="jpeg"):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t, "camera"), format=fmt,
                                                          data=np.frombuffer(data, dtype=np.uint8))

    def image(self, t, array: np.ndarray, encoding: str, step_pad: int = 0, bigendian: bool = False):
        arr = np.ascontiguousarray(array)
        row = arr.reshape(arr.shape[0], -1).view(np.uint8)
        if bigendian:
            row = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder(">"))).reshape(arr.shape[0], -1).view(np.uint8)
        if step_pad:
            row = np.hstack([row, np.zeros((row.shape[0], step_pad), np.uint8)])
        return self.T["sensor_msgs/msg/Image"](header=self.header(t, "camera"), height=arr.shape[0], width=arr.shape[1],
                                                encoding=encoding, is_bigendian=int(bigendian), step=row.shape[1],
                                                data=row.reshape(-1).copy())

    def camera_info(self, t):
        k = np.array([FX, 0.0, CX, 0.0, FY, CY, 0.0, 0.0, 1.0])
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = dict(zip(names, (np.zeros(5), k, np.eye(3).reshape(-1), np.zeros(12))))
        return self.T["sensor_msgs/msg/CameraInfo"](header=self.header(t, "camera"), height=HEIGHT, width=WIDTH,
                                                     distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
                                                     **values)

    def cloud(self, t, points: np.ndarray):
        F = self.T["sensor_msgs/msg/PointField"]
        fields = [F(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
        fields.append(F(name="intensity", offset=12, datatype=7, count=1))
        data = np.column_stack([points, np.ones(len(points))]).astype("<f4").tobytes()
        return self.T["sensor_msgs/msg/PointCloud2"](header=self.header(t, "velodyne"), height=1, width=len(points),
                                                      fields=fields, is_bigendian=False, point_step=16,
                                                      row_step=16 * len(points), data=np.frombuffer(data, np.uint8),
                                                      is_dense=True)


def write_bag(path: Path, msgs: Msgs, items: list[tuple[str, str, float, object]], storage=StoragePlugin.SQLITE3) -> Path:
    """Write ``(topic, msgtype, t, message)`` items (bag time = t)."""
    writer = Writer1(path) if msgs.ros1 else Writer2(path, version=9, storage_plugin=storage)
    with writer:
        connections = {}
        for topic, msgtype, t, message in sorted(items, key=lambda item: item[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=msgs.store)
            raw = msgs.store.serialize_ros1(message, msgtype) if msgs.ros1 else msgs.store.serialize_cdr(message, msgtype)
            writer.write(connections[topic], int(round(t * 1e9)), raw)
    return path


def jpeg(seed: int) -> bytes:
    rgb = np.random.default_rng(seed).integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="JPEG", quality=90)
    return buffer.getvalue()


def depth_mm(i: int) -> np.ndarray:
    depth = np.full((HEIGHT, WIDTH), 1000 + 100 * i, dtype=np.uint16)
    depth[:4, :4] = 0
    return depth


def scan_ranges(i: int) -> list[float]:
    return [1.0 + 0.5 * i, float("inf"), 2.5, float("nan"), 12.0]


def tiny_map(path: Path) -> Path:
    grid = np.zeros((40, 60), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    return save_map(OccupancyMap.from_array(grid, 0.1), path)


def camera_bag_items(m: Msgs, n: int = 10) -> list:
    items = []
    for k in range(60):  # 20 Hz odometry over 3 s
        t = T0 - 0.2 + 0.05 * k
        items.append(("/odom", "nav_msgs/msg/Odometry", t, m.odometry(t)))
    for i in range(n):
        t = T0 + 0.2 * i
        items.append(("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", t, m.compressed(t, jpeg(i))))
        items.append(("/camera/depth", "sensor_msgs/msg/Image", t + 0.01, m.image(t + 0.01, depth_mm(i), "16UC1")))
        items.append(("/scan", "sensor_msgs/msg/LaserScan", t - 0.02, m.scan(t - 0.02, scan_ranges(i))))
        items.append(("/camera/info", "sensor_msgs/msg/CameraInfo", t, m.camera_info(t)))
    return items


CAMERA_TOPICS = BagTopics(image="/camera/image/compressed", depth="/camera/depth", camera_info="/camera/info",
                          odom="/odom", scan="/scan")


def check_camera_dataset(root: Path, n: int, seq_name: str) -> None:
    assert validate_dataset(root).ok
    ds = Dataset.open(root)
    cam = ds.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (WIDTH, HEIGHT, FX, FY, CX, CY)
    assert cam.hfov_deg == pytest.approx(math.degrees(2 * math.atan(WIDTH / (2 * FX))))
    assert ds.mapping_names == [seq_name] and ds.test_names == []  # the first sequence of a dataset maps
    seq = ds.mapping_sequences()[0]
    frames = seq.load()
    assert len(frames) == n
    for i, f in enumerate(frames):
        t = T0 + 0.2 * i
        assert f.t == pytest.approx(t, abs=1e-6)
        expected = true_pose(t)
        np.testing.assert_allclose(f.odom[:2], expected[:2], atol=1e-6)
        assert math.remainder(f.odom[2] - expected[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
        assert f.image == f"images/{i:06d}.jpg" and f.depth == f"depth/{i:06d}.png"
        assert (seq.folder / f.image).read_bytes() == jpeg(i)
        depth = load_depth_image(seq.folder / f.depth)
        assert np.isnan(depth[:4, :4]).all()
        assert np.nanmax(depth) == pytest.approx((1000 + 100 * i) / 1000.0)
        assert box_depth(depth, [0, 0, 500, 500]) == pytest.approx((1000 + 100 * i) / 1000.0)
        r = f.scan.ranges
        assert r[0] == pytest.approx(1.0 + 0.5 * i) and r[1] is None and r[2] == pytest.approx(2.5) and r[3] is None
        assert r[4] is None  # 12 m > range_max 10 m
        assert (f.scan.angle_min, f.scan.angle_increment, f.scan.range_min, f.scan.range_max) == pytest.approx(
            (-1.0, 0.5, 0.1, 10.0))
        # the scan is 20 ms older than the image: the robot's motion since then places the sensor
        np.testing.assert_allclose(f.scan.mount, se2_relative(np.array(true_pose(t)), np.array(true_pose(t - 0.02))),
                                   atol=1e-6)
    source = ds.info.source
    assert source["format"] == "rosbag" and source["sequences"][seq_name]["topics"]["odom"] == "/odom"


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
    items = [("/tf_static", "tf2_msgs/msg/TFMessage", T0 - 1.0,
              m.tf([m.transform(T0 - 1.0, "base_footprint", "base_link", 0.2, 0.0, math.pi / 2)]))]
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
    topics = BagTopics(image="/image_raw", depth="/depth", camera_info="/info", odom="/tf", pointcloud="/points",
                       odom_frame="odom", base_frame="base_link")
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds", topics,
                         BagImportOptions(cloud=CloudSlice(z_band_m=0.1, beams=8), kind="mapping"),
                         gt_tum=tmp_path / "gt.tum")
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
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds",
                         BagTopics(odom="/odom", scan="/scan"), BagImportOptions(every=3, sequence="walk"))
    assert summary.reference == "scan" and summary.written == 4
    frames = Dataset.open(tmp_path / "ds").sequence("walk").load()
    assert [f.t for f in frames] == pytest.approx([T0 - 0.02 + 0.6 * k for k in range(4)], abs=1e-6)
    assert all(f.image is None for f in frames)


def test_unsynchronized_frames_and_gaps_are_dropped_and_warned(tmp_path, caplog):
    m = Msgs(ros1=True)
    items = [item for item in camera_bag_items(m) if not (item[0] == "/scan" and abs(item[2] - (T0 + 0.38)) < 1e-6)]
    items = [item for item in items if not (item[0] == "/odom" and T0 + 0.9 < item[2] < T0 + 1.5)]
    bag = write_bag(tmp_path / "gappy.bag", m, items)
    summary = import_bag([bag], tiny_map(tmp_path / "map.yaml"), tmp_path / "ds", CAMERA_TOPICS,
                         BagImportOptions(max_gap_s=0.5))
    assert summary.dropped["no scan within 0.100 s"] == 1  # half the 5 Hz period
    assert summary.dropped["no odometry at that time"] == 3  # t0 + 1.0, 1.2, 1.4 fall in the gap
    assert summary.written == 6
    assert summary.gaps == ["odometry stream has a 0.60 s gap after t = 1700000000.900 s"]
    assert "gap" in caplog.text


def test_missing_topics_wrong_types_and_bad_bags_are_clear_errors(tmp_path):
    m = Msgs(ros1=True)
    bag = write_bag(tmp_path / "run.bag", m, camera_bag_items(m, n=2))
    map_yaml = tiny_map(tmp_path / "map.yaml")
    with pytest.raises(ImportDataError, match=r"run.bag: topic '/nope' .* not in the bag; it has: /camera/depth "
                                              r"\(sensor_msgs/msg/Image, 2 msgs\)"):
        import_bag([bag], map_yaml, tmp_path / "a", BagTopics(odom="/nope", scan="/scan"))
    with pytest.raises(ImportDataError, match="'/scan' has type sensor_msgs/LaserScan, but image needs"):
        import_bag([bag], map_yaml, tmp_path / "b", BagTopics(odom="/odom", image="/scan", camera_info="/camera/info"))
    with pytest.raises(ImportDataError, match="camera-info-topic"):
        import_bag([bag], map_yaml, tmp_path / "c", BagTopics(odom="/odom", image="/camera/image/compressed",
                                                              camera_info="none"))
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
    args = ["import-bag", str(bag), "--map", str(tiny_map(tmp_path / "map.yaml")), "--out", str(tmp_path / "ds"),
            "--image-topic", "/camera/image/compressed", "--depth-topic", "/camera/depth",
            "--camera-info-topic", "/camera/info", "--odom-topic", "/odom", "--scan-topic", "/scan",
            "--sync-tolerance", "0.03", "--every", "2"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "2 of 4 image frames written" in out and "fx 30.0" in out
    lines = (tmp_path / "ds" / "sequences" / "run" / "frames.jsonl").read_text().splitlines()
    assert [json.loads(line)["image"] for line in lines] == ["images/000000.jpg", "images/000001.jpg"]
    assert main(args[:-4] + ["--out", str(tmp_path / "x"), "--odom-topic", "/missing"]) == 1
    assert "not in the bag" in capsys.readouterr().err


# ------------------------------------------------------------------ pure pieces

def test_interpolation_takes_the_short_way_round_and_respects_gaps():
    poses, ok = interpolate_poses([0.0, 1.0, 5.0], [[0, 0, 3.0], [1, 2, -3.0], [2, 2, -3.0]],
                                  [0.5, -0.01, -0.5, 1.0, 3.0, 5.02], tolerance_s=0.05, max_gap_s=2.0)
    np.testing.assert_array_equal(ok, [True, True, False, True, False, True])
    np.testing.assert_allclose(poses[0, :2], [0.5, 1.0])
    assert abs(poses[0, 2]) == pytest.approx(math.pi, abs=1e-6)
    np.testing.assert_allclose(poses[1], [0.0, 0.0, 3.0])
    np.testing.assert_allclose(poses[5], [2.0, 2.0, -3.0])
    assert np.isnan(poses[2]).all()


def test_nearest_within_tolerance():
    idx = nearest_within([0.0, 1.0, 2.0], [0.04, 0.5, 0.98, 2.2, -1.0], tolerance_s=0.05)
    np.testing.assert_array_equal(idx, [0, -1, 1, -1, -1])
    np.testing.assert_array_equal(nearest_within([], [1.0], 1.0), [-1])


def test_image_decoders_handle_padding_byte_order_and_grey():
    m = Msgs(ros1=False)
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    np.testing.assert_array_equal(decode_image(m.image(0.0, grey, "mono8", step_pad=3)), grey)
    rgba = np.random.default_rng(0).integers(0, 255, (3, 4, 4), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(m.image(0.0, rgba, "bgra8")), rgba[..., 2::-1])
    mm = np.array([[0, 1500], [65535, 20]], dtype=np.uint16)
    depth = decode_depth(m.image(0.0, mm, "16UC1", bigendian=True))
    assert np.isnan(depth[0, 0]) and depth[0, 1] == pytest.approx(1.5) and depth[1, 1] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="bytes do not hold"):
        bad = m.image(0.0, grey, "mono8")
        bad.height = 10
        decode_image(bad)


def test_point_cloud_slice_without_points_in_band():
    m = Msgs(ros1=False)
    scan = pointcloud_to_scan(m.cloud(0.0, np.array([[1.0, 0.0, 1.0], [np.nan, 0.0, 0.0], [0.1, 0.0, 0.0]])),
                              CloudSlice(beams=4))
    assert scan["ranges"] == [None, None, None, None]
    assert scan["angle_min"] == pytest.approx(-3 * math.pi / 4)
