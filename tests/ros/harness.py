"""A real ROS 1 master, a loopback fake VLM, and a publisher that replays a
sequence into topics while recording what the node sends back. Shared by the ROS tests and
``benchmarks/bench_live.py``."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def ros_missing() -> str | None:
    """Why ROS 1 cannot be used here, or None when rospy, tf2_ros and rosmaster are all there."""
    if shutil.which("rosmaster") is None:
        return "rosmaster not found"
    try:
        import rospy  # noqa: F401
        import tf2_ros  # noqa: F401
    except ImportError as error:
        return f"cannot import ROS 1 Python packages ({error})"
    return None


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def ros_env(port: int, home: Path) -> dict[str, str]:
    """Environment of a process talking to the master on ``port`` over loopback only."""
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_IP="127.0.0.1",
        ROS_HOSTNAME="127.0.0.1",
        ROS_HOME=str(home),
        ROS_LOG_DIR=str(home / "log"),
        PYTHONUNBUFFERED="1",
        PYTHONPATH=str(REPO / "src"),
    )
    return env


@contextlib.contextmanager
def ros_master(home: Path) -> Iterator[dict[str, str]]:
    """A ``rosmaster --core`` on a free loopback port; yields the environment that reaches it."""
    import xmlrpc.client

    port = free_port()
    env = ros_env(port, home)
    home.mkdir(parents=True, exist_ok=True)
    master = subprocess.Popen(
        ["rosmaster", "--core", "-p", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 30.0
        while True:
            try:
                xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).getPid("/probe")
                break
            except OSError:
                if time.monotonic() > deadline or master.poll() is not None:
                    raise RuntimeError("rosmaster did not come up") from None
                time.sleep(0.1)
        yield env
    finally:
        master.terminate()
        try:
            master.wait(10)
        except subprocess.TimeoutExpired:
            master.kill()


def frame_image(index: int) -> bytes:
    """A small PNG unique to frame ``index`` (the simulator has no camera images)."""
    from PIL import Image

    buffer = io.BytesIO()
    rgb = (index % 251, (index // 251) % 251, 77)
    Image.new("RGB", (16, 12), rgb).save(buffer, format="PNG")
    return buffer.getvalue()


def fake_vlm(frames: list[Any], domain: str) -> Any:
    """A loopback OpenAI-compatible server answering each frame's image with its stored annotation."""
    import base64

    from tests.perception.vlm.fake_servers import Reply, ScriptedServer, openai_body, openai_error
    from vlmgloc.perception.vlm.replay import annotation_as_answer_text

    answers = {
        hashlib.sha256(frame_image(i)).hexdigest(): annotation_as_answer_text(f.annotation, domain)
        for i, f in enumerate(frames)
        if f.annotation is not None
    }

    def answer(record: Any, _index: int) -> Reply:
        text = json.dumps(record.body)
        start = text.find("base64,")
        end = text.find('"', start)
        digest = hashlib.sha256(base64.b64decode(text[start + 7 : end])).hexdigest() if start >= 0 else ""
        if digest not in answers:
            return Reply(status=400, body=openai_error("unknown image"))
        return Reply(body=openai_body(answers[digest]))

    return ScriptedServer(answer)


def start_node(
    env: dict[str, str],
    dataset: Path,
    vlm_url: str,
    params: dict[str, Any],
    log_path: Path,
    name: str = "vlmgloc",
    namespace: str | None = None,
) -> subprocess.Popen:
    """``vlmgloc ros1`` in its own process (stdout and stderr into ``log_path``)."""
    params_path = log_path.with_suffix(".yaml")
    params_path.write_text(json.dumps(params))
    env = dict(env, OPENAI_API_KEY="sk-loopback")
    if namespace:
        env["ROS_NAMESPACE"] = namespace
    command = [
        sys.executable,
        "-m",
        "vlmgloc.cli",
        "ros1",
        "--dataset",
        str(dataset),
        "--vlm",
        "openai",
        "--base-url",
        vlm_url + "/v1",
        "--params",
        str(params_path),
        "--name",
        name,
    ]
    return subprocess.Popen(
        command, env=env, stdout=log_path.open("w"), stderr=subprocess.STDOUT, start_new_session=True
    )


class Replayer:
    """Publishes frames (odometry, image, scan) like a robot would and records the node's answers.

    ``tf[stamp]`` holds each ``map -> odom`` received (stamp minus the transform tolerance is the
    scan stamp it answers) with its wall receive time; ``sent[stamp]`` the wall time each scan left.
    """

    def __init__(
        self,
        tolerance_s: float,
        cloud: bool = True,
        ns: str = "",
        frames: tuple[str, str, str] = ("map", "odom", "base_link"),
        odom_via_tf: bool = False,
    ):
        import rospy
        from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CompressedImage, LaserScan
        from std_msgs.msg import String
        from tf2_msgs.msg import TFMessage

        self.rospy = rospy
        self.tolerance_s = tolerance_s
        self.frames = frames
        self.odom_via_tf = odom_via_tf
        ns = ns.rstrip("/") + "/" if ns else ""
        self.odom_pub = (
            rospy.Publisher("/tf", TFMessage, queue_size=50)
            if odom_via_tf
            else rospy.Publisher(ns + "odom", Odometry, queue_size=50)
        )
        self.scan_pub = rospy.Publisher(ns + "scan", LaserScan, queue_size=10)
        self.image_pub = rospy.Publisher(ns + "camera/color/image_raw/compressed", CompressedImage, queue_size=5)
        self.initial_pub = rospy.Publisher(ns + "initialpose", PoseWithCovarianceStamped, queue_size=1, latch=True)
        self.tf: dict[float, tuple[np.ndarray, float]] = {}
        self.sent: dict[float, float] = {}
        self.poses: list[Any] = []
        self.clouds: list[Any] = []
        self.states: list[str] = []
        self.texts: list[str] = []
        self.done: set[float] = set()
        self.status: list[dict[str, Any]] = []
        self.received = threading.Condition()  # notified after every message the node sends back
        self._subs = [
            rospy.Subscriber("/tf", TFMessage, self._received(self._on_tf), queue_size=200),
            rospy.Subscriber(
                ns + "amcl_pose", PoseWithCovarianceStamped, self._received(self.poses.append), queue_size=50
            ),
            rospy.Subscriber(
                ns + "vlmgloc/state", String, self._received(lambda m: self.states.append(m.data)), queue_size=20
            ),
            rospy.Subscriber(
                ns + "vlmgloc/scene_text", String, self._received(lambda m: self.texts.append(m.data)), queue_size=50
            ),
            rospy.Subscriber(ns + "vlmgloc/status", String, self._received(self._on_status), queue_size=50),
        ]
        if cloud:  # a subscriber makes the node build and send the 1500-pose cloud at every step
            self._subs.append(
                rospy.Subscriber(ns + "particlecloud", PoseArray, self._received(self.clouds.append), queue_size=5)
            )

    def _received(self, record: Callable[[Any], None]) -> Callable[[Any], None]:
        """A subscriber callback: ``record`` the message, then wake whoever waits in :meth:`wait_until`."""

        def callback(msg: Any) -> None:
            with self.received:
                record(msg)
                self.received.notify_all()

        return callback

    def wait_until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Block until ``condition()`` holds on what the node sent back (checked at each message it sends);
        AssertionError naming ``what`` after ``timeout_s``."""
        with self.received:
            if not self.received.wait_for(condition, timeout_s):
                raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")

    def _on_tf(self, msg: Any) -> None:
        from vlmgloc.ros.messages import pose_of, stamp_seconds

        now = time.perf_counter()
        for t in msg.transforms:
            if (t.header.frame_id, t.child_frame_id) == self.frames[:2]:
                stamp = round(stamp_seconds(t.header.stamp) - self.tolerance_s, 6)
                self.tf[stamp] = (pose_of(t.transform), now)

    def _on_status(self, msg: Any) -> None:
        status = json.loads(msg.data)
        self.status.append(status)
        self.done.add(round(status["stamp"], 6))

    def wait_done(self, stamp: float, timeout_s: float = 30.0) -> bool:
        """Block until the node has answered the scan at ``stamp`` (its ``vlmgloc/status`` line)."""
        key = round(stamp, 6)
        try:
            self.wait_until(lambda: key in self.done, timeout_s, f"the answer to the scan at {stamp:.3f} s")
        except AssertionError:
            return False
        return True

    def wait_connected(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if (
                self.scan_pub.get_num_connections()
                and self.odom_pub.get_num_connections()
                and (self.odom_via_tf or self.image_pub.get_num_connections())
                and self._subs[0].get_num_connections()
                and self._subs[4].get_num_connections()
            ):
                return
            time.sleep(0.05)
        raise TimeoutError("the node did not connect to the replay topics")

    def publish_frame(self, index: int, frame: Any, stamp: float, image: bool = True, lockstep: bool = True) -> None:
        """Publish one frame; with ``lockstep``, return only once the node answered its scan (so a busy
        machine slows the replay instead of making the node drop scans)."""
        from geometry_msgs.msg import Quaternion
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CompressedImage, LaserScan

        from vlmgloc.ros.messages import quaternion_xyzw

        rospy = self.rospy
        t = rospy.Time.from_sec(stamp)
        x, y, theta = frame.odom
        if self.odom_via_tf:
            from geometry_msgs.msg import TransformStamped
            from tf2_msgs.msg import TFMessage

            tf = TransformStamped()
            tf.header.stamp, tf.header.frame_id, tf.child_frame_id = t, self.frames[1], self.frames[2]
            tf.transform.translation.x, tf.transform.translation.y = float(x), float(y)
            tf.transform.rotation = Quaternion(*map(float, quaternion_xyzw(theta)))
            self.odom_pub.publish(TFMessage(transforms=[tf]))
        else:
            odom = Odometry()
            odom.header.stamp, odom.header.frame_id, odom.child_frame_id = t, self.frames[1], self.frames[2]
            odom.pose.pose.position.x, odom.pose.pose.position.y = float(x), float(y)
            odom.pose.pose.orientation = Quaternion(*map(float, quaternion_xyzw(theta)))
            self.odom_pub.publish(odom)
        if image:
            img = CompressedImage()
            img.header.stamp, img.header.frame_id, img.format = t, "camera", "png"
            img.data = frame_image(index)
            self.image_pub.publish(img)
        time.sleep(0.003)  # odometry first, as a robot's odometry runs ahead of its scans
        scan = LaserScan()
        scan.header.stamp, scan.header.frame_id = t, self.frames[2]
        s = frame.scan
        scan.angle_min, scan.angle_increment = s.angle_min, s.angle_increment
        scan.angle_max = s.angle_min + s.angle_increment * (len(s.ranges) - 1)
        scan.range_min, scan.range_max = s.range_min, s.range_max
        scan.ranges = [float("inf") if r is None else float(r) for r in s.ranges]
        self.sent[round(stamp, 6)] = time.perf_counter()
        self.scan_pub.publish(scan)
        if lockstep and not self.wait_done(stamp):
            raise TimeoutError(f"the node did not answer the scan at {stamp:.3f} s within 30 s")

    def publish_initial_pose(self, pose: np.ndarray, sigma_xy: float, sigma_theta: float, stamp: float) -> None:
        from geometry_msgs.msg import PoseWithCovarianceStamped, Quaternion

        from vlmgloc.ros.messages import quaternion_xyzw

        msg = PoseWithCovarianceStamped()
        msg.header.stamp, msg.header.frame_id = self.rospy.Time.from_sec(stamp), self.frames[0]
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
        msg.pose.pose.orientation = Quaternion(*map(float, quaternion_xyzw(pose[2])))
        cov = np.zeros((6, 6))
        cov[0, 0] = cov[1, 1] = sigma_xy**2
        cov[5, 5] = sigma_theta**2
        msg.pose.covariance = cov.reshape(-1).tolist()
        self.initial_pub.publish(msg)

    def latencies_s(self) -> np.ndarray:
        """Wall seconds from each scan leaving to its map -> odom arriving."""
        return np.array([self.tf[s][1] - sent for s, sent in self.sent.items() if s in self.tf])

    def close(self) -> None:
        for sub in self._subs:
            sub.unregister()
        for pub in (self.odom_pub, self.scan_pub, self.image_pub, self.initial_pub):
            pub.unregister()


def with_frame_images(source: Path, root: Path, sequence: str = "test_00") -> Path:
    """A copy of the dataset ``source`` at ``root`` with ``frame_image(i)`` stored for every frame of
    ``sequence``, so the replay VLM can match bag images to the stored answers."""
    shutil.copytree(source, root)
    folder = root / "sequences" / sequence
    (folder / "images").mkdir()
    lines = (folder / "frames.jsonl").read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        data = json.loads(line)
        (folder / "images" / f"{i:04d}.png").write_bytes(frame_image(i))
        data["image"] = f"images/{i:04d}.png"
        out.append(json.dumps(data))
    (folder / "frames.jsonl").write_text("\n".join(out) + "\n")
    return root


def write_input_bag(
    path: Path,
    frames: list[Any],
    storage: str,
    scan_topic: str = "/scan",
    odom_frame: str = "odom",
    base_frame: str = "base_link",
    with_tf: bool = False,
    time_offset_s: float = 0.0,
    first_index: int = 0,
) -> Path:
    """odom, compressed image (``frame_image(first_index + i)``) and scan of every frame, stamped with the
    frame time plus ``time_offset_s``; ``with_tf`` adds ``/tf`` odom -> base as a robot records it.
    ``storage``: mcap or sqlite3 (ROS 2 folders) or ros1 (a .bag file)."""
    from rosbags.typesys import Stores, get_typestore

    from vlmgloc.ros.bag import message
    from vlmgloc.ros.messages import quaternion_xyzw, split_stamp

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {
        "/odom": "nav_msgs/msg/Odometry",
        "/camera/color/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        scan_topic: "sensor_msgs/msg/LaserScan",
    }
    if with_tf:
        types["/tf"] = "tf2_msgs/msg/TFMessage"
        if "tf2_msgs/msg/TFMessage" not in ts.fielddefs:  # the ROS 1 store lacks tf2_msgs
            from rosbags.typesys import get_types_from_msg

            ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))

    def header(stamp: float, frame: str) -> Any:
        sec, nsec = split_stamp(stamp)
        time_msg = message(ts, "builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)
        return message(ts, "std_msgs/msg/Header", stamp=time_msg, frame_id=frame)

    if ros1:
        from rosbags.rosbag1 import Writer as Ros1Writer

        writer: Any = Ros1Writer(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = ts.serialize_cdr
    writer.open()
    conns = {t: writer.add_connection(t, m, typestore=ts) for t, m in types.items()}
    for i, f in enumerate(frames):
        t = f.t + time_offset_s
        ns = int(round(t * 1e9))
        q = quaternion_xyzw(f.odom[2])
        orientation = message(ts, "geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3])
        position = message(ts, "geometry_msgs/msg/Point", x=f.odom[0], y=f.odom[1], z=0.0)
        pose = message(ts, "geometry_msgs/msg/Pose", position=position, orientation=orientation)
        odom = message(
            ts,
            "nav_msgs/msg/Odometry",
            header=header(t, odom_frame),
            child_frame_id=base_frame,
            pose=message(ts, "geometry_msgs/msg/PoseWithCovariance", pose=pose),
        )
        image = message(
            ts,
            "sensor_msgs/msg/CompressedImage",
            header=header(t, "camera"),
            format="png",
            data=np.frombuffer(frame_image(first_index + i), dtype=np.uint8).copy(),
        )
        s = f.scan
        scan = message(
            ts,
            "sensor_msgs/msg/LaserScan",
            header=header(t, base_frame),
            angle_min=s.angle_min,
            angle_max=s.angle_min + s.angle_increment * (len(s.ranges) - 1),
            angle_increment=s.angle_increment,
            range_min=s.range_min,
            range_max=s.range_max,
            ranges=np.array([np.inf if r is None else r for r in s.ranges], dtype=np.float32),
        )
        written = [("/odom", odom, 0), ("/camera/color/image_raw/compressed", image, 1), (scan_topic, scan, 2)]
        if with_tf:
            translation = message(ts, "geometry_msgs/msg/Vector3", x=f.odom[0], y=f.odom[1], z=0.0)
            transform = message(ts, "geometry_msgs/msg/Transform", translation=translation, rotation=orientation)
            stamped = message(
                ts,
                "geometry_msgs/msg/TransformStamped",
                header=header(t, odom_frame),
                child_frame_id=base_frame,
                transform=transform,
            )
            written.insert(0, ("/tf", message(ts, "tf2_msgs/msg/TFMessage", transforms=[stamped]), 0))
        for topic, msg, offset in written:
            writer.write(conns[topic], ns + offset, serialize(msg, types[topic]))
    writer.close()
    return path
