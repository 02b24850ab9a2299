"""The ROS 1 node: topics and services in the shape of ROS 1 amcl, over ``vlmgloc.live``.

Subscribes ``scan`` (LaserScan), ``odom`` (Odometry; or odom -> base from TF with ``odom_from_tf``),
``camera/color/image_raw/compressed`` (CompressedImage), ``camera/color/camera_info`` and
``initialpose`` (PoseWithCovarianceStamped). Publishes ``amcl_pose`` (PoseWithCovarianceStamped,
latched), ``particlecloud`` (PoseArray, from its own thread, only while subscribed),
``vlmgloc/scene_text`` and ``vlmgloc/state`` (String), ``vlmgloc/status`` (String, one JSON line per
scan: stamp, state, timing), and the ``map -> odom`` TF post-dated by ``transform_tolerance``.
Services ``global_localization`` and ``request_nomotion_update`` (std_srvs/Empty). The occupancy grid
can come from the latched ``map`` topic or the ``static_map`` service, checked against the dataset's.

Each subscriber runs in its own rospy thread; the live core is thread-safe, so the callbacks only
convert messages and call it.
"""

from __future__ import annotations

import functools
import signal
import struct
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from vlmgloc.errors import MissingDependencyError, VlmGlocError
from vlmgloc.live import LiveLocalizer, LiveObserver, LivePose, LiveState
from vlmgloc.ros.messages import (
    bad_scan_line,
    image_bytes_of_compressed,
    pose_of,
    quaternion_xyzw,
    scan_of_laserscan,
    stamp_seconds,
)
from vlmgloc.ros.params import ROS1_TOPICS, NodeParams
from vlmgloc.ros.replay_watch import ReplayWatch
from vlmgloc.ros.state import PublishedState

if TYPE_CHECKING:
    from vlmgloc.maps.occupancy import OccupancyMap
    from vlmgloc.ros.setup import LiveSetup

__all__ = ["import_rospy", "Ros1Node", "CloudPublisher", "run_node", "DEBIAN_PACKAGES", "lookup_within_wall_time"]

SCAN_QUEUE = 10
"""Scans waiting for the filter: like amcl's message-filter queue, a burst (a slow step, a busy CPU)
is worked off in order instead of dropped; only a node slower than the scan rate for a whole second
loses the oldest ones."""

REPLAY_WARNING_PERIOD_S = 30.0
"""While ``--vlm replay`` answers nothing, the warning is repeated this often (wall seconds)."""

DEBIAN_PACKAGES = (
    "ros-core python3-rospy python3-tf2-ros python3-sensor-msgs python3-geometry-msgs "
    "python3-nav-msgs python3-std-srvs python3-std-msgs python3-visualization-msgs"
)


TF_POLL_S = 0.005
"""How often a scan waiting for its odom -> base transform asks the buffer again (wall seconds)."""


def lookup_within_wall_time(
    tf_buffer: Any,
    target: str,
    source: str,
    stamp: Any,
    tolerance_s: float,
    waitable: tuple[type[BaseException], ...],
) -> Any:
    """``tf_buffer.lookup_transform(target, source, stamp)``, waiting up to ``tolerance_s`` *wall* seconds
    for a transform that is not in the buffer yet (``waitable``: the exceptions that mean "not yet").

    tf2_ros's own timeout is counted on the ROS clock: under ``use_sim_time`` a clock that stops (a bag
    that ended or paused) never lets it run out, and the scan callback would wait forever for a transform
    published after its scan. Like amcl's message filter, a scan is held until its transform arrives;
    unlike it, the hold is bounded by the clock on the wall."""
    deadline = time.monotonic() + max(0.0, tolerance_s)
    while True:
        try:
            return tf_buffer.lookup_transform(target, source, stamp)
        except waitable:
            if time.monotonic() >= deadline:
                raise
            time.sleep(TF_POLL_S)


def import_rospy() -> Any:
    """``rospy``, or a clear error saying how to install ROS 1 from Debian."""
    try:
        import rospy
    except ImportError:
        raise MissingDependencyError(
            "the ROS 1 node needs rospy: run `make system-deps` (Debian: apt-get install "
            f"{DEBIAN_PACKAGES}; the venv reaches /usr/lib/python3/dist-packages through a .pth file)"
        ) from None
    return rospy


@functools.cache
def _packed_pose_array_class() -> Any:
    from geometry_msgs.msg import PoseArray

    class PackedPoseArray(PoseArray):  # type: ignore[misc]
        """A PoseArray whose poses are already in wire layout (``_wire``: count + 7 float64 each)."""

        __slots__ = ("_wire",)

        def serialize(self, buff: Any) -> None:
            PoseArray(header=self.header).serialize(buff)  # the header (with rospy's seq) and a count of 0
            buff.seek(-4, 1)
            buff.write(self._wire)

    return PackedPoseArray


def packed_pose_array(stamp: Any, frame_id: str, poses: np.ndarray) -> Any:
    """A ``geometry_msgs/PoseArray`` of ``[x, y, yaw]`` rows that serializes its poses from one numpy
    array (7 float64 per pose, the wire layout) instead of one rospy ``Pose`` object each: the same
    bytes on the wire, a fraction of the Python work for a 1500-particle cloud."""
    packed = np.zeros((len(poses), 7), dtype="<f8")
    packed[:, :2] = poses[:, :2]
    packed[:, 5] = np.sin(0.5 * poses[:, 2])
    packed[:, 6] = np.cos(0.5 * poses[:, 2])
    cloud = _packed_pose_array_class()()
    cloud.header.stamp, cloud.header.frame_id = stamp, frame_id
    cloud._wire = struct.pack("<I", len(poses)) + packed.tobytes()
    return cloud


class CloudPublisher:
    """Publishes the particle cloud from its own thread, so building the ~1500-pose PoseArray and
    serializing it never sits on the scan path. Latest wins: a cloud not yet sent is replaced."""

    def __init__(self, publisher: Any, frame_id: str):
        self.publisher = publisher
        self.frame_id = frame_id
        self._slot: tuple[Any, np.ndarray] | None = None
        self._ready = threading.Condition()
        self._stopped = False
        self.sent = 0
        self._thread = threading.Thread(target=self._run, name="vlmgloc-particlecloud", daemon=True)
        self._thread.start()

    def wanted(self) -> bool:
        return bool(self.publisher.get_num_connections() > 0)

    def offer(self, stamp: Any, poses: np.ndarray) -> None:
        with self._ready:
            self._slot = (stamp, poses)
            self._ready.notify()

    def _run(self) -> None:
        while True:
            with self._ready:
                while self._slot is None and not self._stopped:
                    self._ready.wait()
                if self._stopped:
                    return
                assert self._slot is not None
                stamp, poses = self._slot
                self._slot = None
            cloud = packed_pose_array(stamp, self.frame_id, poses)
            try:
                self.publisher.publish(cloud)
            except Exception:  # rospy.ROSException once the node shuts down
                return
            self.sent += 1

    def close(self) -> None:
        with self._ready:
            self._stopped = True
            self._ready.notify()
        self._thread.join(5.0)


class Ros1Node:
    """Wires one :class:`LiveLocalizer` to ROS 1 (call after ``rospy.init_node``)."""

    def __init__(
        self,
        live: LiveLocalizer,
        params: NodeParams,
        camera: Any | None = None,
        observers: Sequence[LiveObserver] = (),
    ):
        rospy = import_rospy()
        import tf2_ros
        from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CameraInfo, CompressedImage, LaserScan
        from std_msgs.msg import String
        from std_srvs.srv import Empty

        self.rospy = rospy
        self.live = live
        self.params = params
        self.camera = camera
        self._camera_checked = False
        self._frames_checked: set[str] = set()
        self._stopped = False
        self.state = PublishedState(params.state_hold_updates)
        self.observers = tuple(observers)  # a viewer: told each scan and image, added to the core for answers
        for observer in self.observers:
            live.add_observer(observer)
        self.replay = ReplayWatch.attach(live)
        self._replay_warned = -REPLAY_WARNING_PERIOD_S
        self.pose_pub = rospy.Publisher(
            params.topic("pose", ROS1_TOPICS), PoseWithCovarianceStamped, queue_size=2, latch=True
        )
        self.cloud = CloudPublisher(
            rospy.Publisher(params.topic("particle_cloud", ROS1_TOPICS), PoseArray, queue_size=2),
            params.global_frame_id,
        )
        self.text_pub = rospy.Publisher("vlmgloc/scene_text", String, queue_size=5)
        self.state_pub = rospy.Publisher("vlmgloc/state", String, queue_size=5, latch=True)
        self.status_pub = rospy.Publisher("vlmgloc/status", String, queue_size=20)
        self.tf = tf2_ros.TransformBroadcaster()
        self.tf_buffer: Any | None = None  # a tf2_ros.Buffer when odometry comes from /tf
        if params.odom_from_tf:
            self.tf_buffer = tf2_ros.Buffer(rospy.Duration(30.0))
            self._tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.subscribers = [
            rospy.Subscriber(params.scan_topic, LaserScan, self._on_scan, queue_size=SCAN_QUEUE, buff_size=2**22),
            rospy.Subscriber(params.image_topic, CompressedImage, self._on_image, queue_size=2, buff_size=2**24),
            rospy.Subscriber(params.camera_info_topic, CameraInfo, self._on_camera_info, queue_size=1),
            rospy.Subscriber(params.initial_pose_topic, PoseWithCovarianceStamped, self._on_initial_pose, queue_size=1),
        ]
        if not params.odom_from_tf:
            self.subscribers.append(rospy.Subscriber(params.odom_topic, Odometry, self._on_odom, queue_size=50))
        self.services = [
            rospy.Service("global_localization", Empty, self._global_localization),
            rospy.Service("request_nomotion_update", Empty, self._nomotion_update),
        ]
        self._msgs = {
            "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
            "String": String,
            "Empty": Empty,
        }
        if params.set_initial_pose:
            live.set_initial_pose(
                [params.initial_pose_x, params.initial_pose_y, params.initial_pose_a],
                np.diag([params.initial_cov_xx, params.initial_cov_yy, params.initial_cov_aa]),
            )
        if self.replay is not None:
            rospy.logwarn(self.replay.start_line())
        self._publish_state(self.state.command(live.state))
        self.recorder = None  # lifelong: ~record_shift saves the shift as an update run (vlmgloc update-map)
        if params.record_shift:
            from vlmgloc.live.shift_recorder import ShiftRecorder

            self.recorder = ShiftRecorder(params.record_shift)
            self.recorder.attach(live)

    # ----------------------------------------------------------------- callbacks
    def _check_frame(self, what: str, frame: str, expected: str, consequence: str) -> None:
        """Warn once per input when its frame is not the configured one (the data decides; the setting
        may be wrong)."""
        frame = frame.lstrip("/")
        if what in self._frames_checked or not frame:
            return
        self._frames_checked.add(what)
        if frame != expected:
            self.rospy.logwarn(
                f"{what} is in frame '{frame}', but the node is configured for '{expected}': {consequence}"
            )

    def _on_odom(self, msg: Any) -> None:
        self._check_frame(
            "odometry child_frame_id",
            msg.child_frame_id,
            self.params.base_frame_id,
            "set base_frame_id to the robot's base frame",
        )
        self._check_frame(
            "odometry header.frame_id", msg.header.frame_id, self.params.odom_frame_id, "map -> odom will not connect"
        )
        try:
            self.live.on_odometry(stamp_seconds(msg.header.stamp), pose_of(msg.pose.pose))
        except (ValueError, VlmGlocError) as error:  # a zero quaternion, a NaN: one line, not a traceback
            self.rospy.logwarn_throttle(5.0, f"ignoring an odometry message: {error}")

    def _odom_from_tf(self, tf_buffer: Any, stamp: Any) -> None:
        import tf2_ros

        try:
            transform = lookup_within_wall_time(
                tf_buffer,
                self.params.odom_frame_id,
                self.params.base_frame_id,
                stamp,
                self.params.transform_tolerance,
                (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException),
            )
        except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException) as error:
            self.rospy.logwarn_throttle(5.0, f"no {self.params.odom_frame_id} -> {self.params.base_frame_id}: {error}")
            return
        try:
            self.live.on_odometry(stamp_seconds(transform.header.stamp), pose_of(transform.transform))
        except (ValueError, VlmGlocError) as error:
            self.rospy.logwarn_throttle(5.0, f"ignoring an odometry transform: {error}")

    def _on_scan(self, msg: Any) -> None:
        started = time.perf_counter()
        self._check_frame(
            "the scan",
            msg.header.frame_id,
            self.params.base_frame_id,
            "vlmgloc takes the scan as taken at the base (no laser extrinsics)",
        )
        if self.tf_buffer is not None:
            self._odom_from_tf(self.tf_buffer, msg.header.stamp)
        stamp = stamp_seconds(msg.header.stamp)
        try:
            scan = scan_of_laserscan(msg)
        except ValueError as error:  # pydantic's ValidationError is one
            self.rospy.logwarn_throttle(5.0, bad_scan_line(stamp, error))
            self._publish_status({"stamp": stamp, "skipped": str(error)})
            return
        if self.recorder is not None:
            self.recorder.on_scan(stamp, scan)
        for observer in self.observers:
            observer.on_scan(stamp, scan)
        live = self.live.on_scan(stamp, scan)
        if live is not None:
            self.publish(live, msg.header.stamp, started)
        else:
            self._publish_status({"stamp": stamp, "skipped": "no odometry at this stamp"})

    def _on_image(self, msg: Any) -> None:
        data = image_bytes_of_compressed(msg)
        if data is None:
            self.rospy.logwarn_throttle(10.0, f"compressed image format '{msg.format}' is neither JPEG nor PNG")
            return
        if self.live.perceiver is not None and self.live.perceiver.annotator is not None:
            for observer in self.observers:
                observer.on_image(stamp_seconds(msg.header.stamp), data)
            self.live.on_image(stamp_seconds(msg.header.stamp), data)
        if self.replay is not None:
            self._warn_replay()

    def _warn_replay(self) -> None:
        now = time.monotonic()
        if self.replay is None or now - self._replay_warned < REPLAY_WARNING_PERIOD_S:
            return
        warning = self.replay.warning()
        if warning is not None:
            self._replay_warned = now
            self.rospy.logwarn(warning)

    def _on_camera_info(self, msg: Any) -> None:
        if self._camera_checked or self.camera is None:
            return
        self._camera_checked = True
        k = list(msg.K)
        if k[0] > 0 and abs(k[0] - float(self.camera.fx)) > 0.02 * float(self.camera.fx):
            self.rospy.logwarn(
                f"camera_info fx {k[0]:.1f} differs from the map's camera fx {self.camera.fx:.1f}: "
                "bearings of boxes will not match the semantic map"
            )

    def _on_initial_pose(self, msg: Any) -> None:
        frame = msg.header.frame_id.lstrip("/")
        if frame and frame != self.params.global_frame_id:
            self.rospy.logwarn(
                f"ignoring an initial pose in frame '{frame}' (expected '{self.params.global_frame_id}')"
            )
            return
        stamp = stamp_seconds(msg.header.stamp)
        try:
            self.live.set_initial_pose(pose_of(msg.pose.pose), list(msg.pose.covariance), stamp if stamp > 0 else None)
        except (ValueError, VlmGlocError) as error:
            self.rospy.logwarn(f"ignoring an initial pose: {error}")
            return
        self.rospy.loginfo("initial pose set: %s", np.round(pose_of(msg.pose.pose), 3).tolist())
        self._publish_state(self.state.command(self.live.state))

    def _global_localization(self, _request: Any) -> Any:
        self.live.relocalize()
        self.rospy.loginfo("global localization: particles spread over the free space")
        self._publish_state(self.state.command(self.live.state))
        return self._msgs["Empty"]._response_class()

    def _nomotion_update(self, _request: Any) -> Any:
        self.live.nomotion_update()
        return self._msgs["Empty"]._response_class()

    # ----------------------------------------------------------------- output
    def _publish_state(self, state: LiveState | None) -> None:
        if state is not None:
            self.state_pub.publish(self._msgs["String"](data=state.value))

    def publish(self, live: LivePose, stamp: Any, started: float | None = None) -> None:
        """TF at every scan; pose after a filter step and the cloud handed to its thread; scene text when
        one was applied; the state through its hysteresis."""
        rospy = self.rospy
        if self.params.tf_broadcast and live.map_to_odom is not None:
            from geometry_msgs.msg import TransformStamped

            t = TransformStamped()
            t.header.stamp = stamp + rospy.Duration(self.params.transform_tolerance)
            t.header.frame_id = self.params.global_frame_id
            t.child_frame_id = self.params.odom_frame_id
            t.transform.translation.x, t.transform.translation.y = (
                float(live.map_to_odom[0]),
                float(live.map_to_odom[1]),
            )
            q = quaternion_xyzw(float(live.map_to_odom[2]))
            t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w = map(
                float, q
            )
            self.tf.sendTransform(t)
        if live.updated:
            if live.pose is not None and live.covariance is not None:
                msg = self._msgs["PoseWithCovarianceStamped"]()
                msg.header.stamp, msg.header.frame_id = stamp, self.params.global_frame_id
                _fill_pose(msg.pose.pose, live.pose)
                msg.pose.covariance = live.covariance_6x6()
                self.pose_pub.publish(msg)
            if self.cloud.wanted():
                self.cloud.offer(stamp, self.live.particle_cloud()[0])
        if live.semantic_applied:
            self.text_pub.publish(self._msgs["String"](data=live.scene_text))
        self._publish_state(self.state.observe(live.state, live.updated))
        self._publish_status(
            {
                "stamp": live.stamp,
                "state": live.state.value,
                "withheld": live.withheld,
                "updated": live.updated,
                "particles": live.n_particles,
                "mode_weight": round(live.mode_weight, 4),
                "filter_ms": round(1e3 * live.filter_s, 3),
                "total_ms": round(1e3 * live.total_s, 3),
                "node_ms": None if started is None else round(1e3 * (time.perf_counter() - started), 3),
                "semantic_applied": live.semantic_applied,
            }
        )

    def _publish_status(self, status: dict[str, Any]) -> None:
        """One JSON line per scan on ``vlmgloc/status`` (diagnostics; replays pace themselves on it)."""
        import json

        self.status_pub.publish(self._msgs["String"](data=json.dumps(status)))

    def shutdown(self) -> None:
        """Unsubscribe, stop the services and the cloud thread, close the live core (once)."""
        if self._stopped:
            return
        self._stopped = True
        for subscriber in self.subscribers:
            subscriber.unregister()
        for service in self.services:
            service.shutdown("node stopping")
        self.cloud.close()
        self.live.close()
        if self.recorder is not None:
            self.recorder.close()


def _fill_pose(pose: Any, xyt: np.ndarray) -> Any:
    pose.position.x, pose.position.y, pose.position.z = float(xyt[0]), float(xyt[1]), 0.0
    q = quaternion_xyzw(float(xyt[2]))
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = map(float, q)
    return pose


def run_node(
    params: NodeParams,
    build: Callable[[NodeParams], LiveSetup],
    node_name: str = "vlmgloc",
    ros_args: Sequence[str] = (),
) -> None:
    """Start the node and block until ROS shuts it down (Ctrl-C, rosnode kill); cleans up on the way out.

    ``ros_args``: ROS command-line arguments (``scan:=/base_scan``, ``__name:=``, ``__ns:=``,
    ``__log:=``, ``_param:=value``), as roslaunch passes them. ``build(params) -> LiveSetup`` makes
    the live core once the private parameters (``~name``: a launch file's ``<param>``, ``_name:=``)
    have been merged over ``params``; with ``map_source`` topic or service the grid from ROS is
    checked against the dataset's before the node subscribes to anything.
    """
    import sys

    from vlmgloc.ros.map_source import check_same_grid, wait_for_ros_map

    rospy = import_rospy()
    # rospy's own SIGINT handler runs the shutdown hooks inside the handler, which deadlocks when the
    # signal lands during a call to the master (rospy holds the master proxy's lock there); the node
    # keeps Python's KeyboardInterrupt while it loads and then stops from its own loop (below).
    rospy.init_node(node_name, argv=[sys.argv[0], *ros_args], disable_signals=True)
    private = rospy.get_param("~", {})
    if private:
        name = rospy.get_name()
        params = NodeParams.from_mapping(params.model_dump() | dict(private), where=f"ROS parameters of {name}")
    ros_map: OccupancyMap | None = None
    if params.map_source != "dataset":
        ros_map = wait_for_ros_map(rospy, params.map_source, params.map_topic, params.map_service, params.map_wait_s)
    setup = build(params)
    if ros_map is not None:
        try:
            warning = check_same_grid(ros_map, setup.dataset.map)
        except Exception:
            setup.live.close()
            raise
        if warning is not None:
            rospy.logwarn(warning)
        else:
            rospy.loginfo("the map from %s is the dataset's grid", ros_map.source)
    node = Ros1Node(setup.live, params, getattr(setup.dataset, "camera", None), setup.observers)
    rospy.on_shutdown(node.shutdown)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        _serve(rospy, setup, params, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        rospy.signal_shutdown("vlmgloc stopping")  # runs node.shutdown (a hook) in this thread, not a handler


def _serve(rospy: Any, setup: LiveSetup, params: NodeParams, stop: threading.Event) -> None:
    """Say the node is ready, then wait until a signal (``stop``) or ROS (``rosnode kill``) ends it."""
    rospy.loginfo(
        "vlmgloc ready: %s -> %s -> %s, %d particles, state %s, use_sim_time %s",
        params.global_frame_id,
        params.odom_frame_id,
        params.base_frame_id,
        len(setup.live.filter.particles),
        setup.live.state.value,
        bool(rospy.get_param("/use_sim_time", False)),
    )
    while not stop.wait(0.2) and not rospy.is_shutdown():
        pass
