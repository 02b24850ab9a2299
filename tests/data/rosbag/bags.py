"""Small ROS 1 and ROS 2 bags written with rosbags' writers (real serialized messages) for the import tests:
message builders for both typestores, a bag writer, a camera robot's topics and the check of what it imports to."""

from __future__ import annotations

import io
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

from vlmgloc.data import Dataset, validate_dataset  # noqa: E402
from vlmgloc.data.depth import box_depth, load_depth_image  # noqa: E402
from vlmgloc.data.rosbag import BagTopics  # noqa: E402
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
            self.store.register(
                get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
            )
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
            twist=self.T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov
        )
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(t, "odom"), child_frame_id="base_link", pose=pose, twist=twist
        )

    def transform(self, t, parent, child, x, y, yaw):
        q = yaw_to_quaternion(yaw)
        tr = self.T["geometry_msgs/msg/Transform"](
            translation=self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
            rotation=self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )
        return self.T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child, transform=tr
        )

    def tf(self, transforms):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def scan(self, t, ranges):
        return self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(t, "laser"),
            angle_min=-1.0,
            angle_max=1.0,
            angle_increment=0.5,
            time_increment=0.0,
            scan_time=0.1,
            range_min=0.1,
            range_max=10.0,
            ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )

    def compressed(self, t, data: bytes, fmt="jpeg"):
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t, "camera"), format=fmt, data=np.frombuffer(data, dtype=np.uint8)
        )

    def image(self, t, array: np.ndarray, encoding: str, step_pad: int = 0, bigendian: bool = False):
        arr = np.ascontiguousarray(array)
        row = arr.reshape(arr.shape[0], -1).view(np.uint8)
        if bigendian:
            row = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder(">"))).reshape(arr.shape[0], -1).view(np.uint8)
        if step_pad:
            row = np.hstack([row, np.zeros((row.shape[0], step_pad), np.uint8)])
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t, "camera"),
            height=arr.shape[0],
            width=arr.shape[1],
            encoding=encoding,
            is_bigendian=int(bigendian),
            step=row.shape[1],
            data=row.reshape(-1).copy(),
        )

    def camera_info(self, t):
        k = np.array([FX, 0.0, CX, 0.0, FY, CY, 0.0, 0.0, 1.0])
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = dict(zip(names, (np.zeros(5), k, np.eye(3).reshape(-1), np.zeros(12))))
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t, "camera"),
            height=HEIGHT,
            width=WIDTH,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **values,
        )

    def cloud(self, t, points: np.ndarray):
        F = self.T["sensor_msgs/msg/PointField"]
        fields = [F(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
        fields.append(F(name="intensity", offset=12, datatype=7, count=1))
        data = np.column_stack([points, np.ones(len(points))]).astype("<f4").tobytes()
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(t, "velodyne"),
            height=1,
            width=len(points),
            fields=fields,
            is_bigendian=False,
            point_step=16,
            row_step=16 * len(points),
            data=np.frombuffer(data, np.uint8),
            is_dense=True,
        )


def write_bag(
    path: Path, msgs: Msgs, items: list[tuple[str, str, float, object]], storage=StoragePlugin.SQLITE3
) -> Path:
    """Write ``(topic, msgtype, t, message)`` items (bag time = t)."""
    writer = Writer1(path) if msgs.ros1 else Writer2(path, version=9, storage_plugin=storage)
    with writer:
        connections = {}
        for topic, msgtype, t, message in sorted(items, key=lambda item: item[2]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=msgs.store)
            raw = (
                msgs.store.serialize_ros1(message, msgtype) if msgs.ros1 else msgs.store.serialize_cdr(message, msgtype)
            )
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


CAMERA_TOPICS = BagTopics(
    image="/camera/image/compressed", depth="/camera/depth", camera_info="/camera/info", odom="/odom", scan="/scan"
)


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
            (-1.0, 0.5, 0.1, 10.0)
        )
        # the scan is 20 ms older than the image: the robot's motion since then places the sensor
        np.testing.assert_allclose(
            f.scan.mount, se2_relative(np.array(true_pose(t)), np.array(true_pose(t - 0.02))), atol=1e-6
        )
    source = ds.info.source
    assert source["format"] == "rosbag" and source["sequences"][seq_name]["topics"]["odom"] == "/odom"


LIDAR_X = 0.10


def static_tf(m: Msgs, t: float):
    """base_link -> laser 0.10 m ahead; base_link -> camera_link 0.05 ahead, 0.3 up, turned 0.1 rad; optical frame."""
    optical = m.transform(t, "camera_link", "camera_optical_frame", 0.0, 0.0, 0.0)
    q = (-0.5, 0.5, -0.5, 0.5)  # the ROS optical rotation (rpy -pi/2, 0, -pi/2)
    optical.transform.rotation = m.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
    camera = m.transform(t, "base_link", "camera_link", 0.05, 0.0, 0.1)
    camera.transform.translation.z = 0.3
    return m.tf([m.transform(t, "base_link", "laser", LIDAR_X, 0.0, 0.0), camera, optical])


def scan_msg(m: Msgs, t: float, frame="laser", ranges=(1.0, 2.0, 3.0, 2.0, 1.0)):
    msg = m.scan(t, list(ranges))
    msg.header.frame_id = frame
    return msg


def turtlebot_items(m: Msgs, seconds=3.0, camera_skew=0.0, scan_jitter=0.0, seed=0):
    """10 Hz compressed camera, 5 Hz lidar, 20 Hz /odom, /tf_static; bag time = true time (+ small latency)."""
    rng = np.random.default_rng(seed)
    items = [("/tf_static", "tf2_msgs/msg/TFMessage", T0 - 0.5, static_tf(m, T0 - 0.5))]
    for k in range(int(seconds * 20) + 6):
        t = T0 - 0.1 + 0.05 * k
        items.append(("/odom", "nav_msgs/msg/Odometry", t + 0.002, m.odometry(t)))
    for i in range(int(seconds * 10)):
        t = T0 + 0.1 * i
        image = m.compressed(t + camera_skew, jpeg(i))
        image.header.frame_id = "camera_optical_frame"
        items.append(("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t + 0.01, image))
        info = m.camera_info(t + camera_skew)
        items.append(("/camera/camera_info", "sensor_msgs/msg/CameraInfo", t + 0.01, info))
    for j in range(int(seconds * 5)):
        t = T0 + 0.033 + 0.2 * j + rng.uniform(-scan_jitter, scan_jitter)
        items.append(("/scan", "sensor_msgs/msg/LaserScan", t + 0.005, scan_msg(m, t)))
    return items


def garbage_in_the_middle(path: Path, size: int = 20_000, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    middle = int(len(data) * at)
    data[middle : middle + size] = np.random.default_rng(7).integers(0, 256, size, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
