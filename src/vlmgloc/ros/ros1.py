"""The ROS 1 node: topics and services in the shape of amcl / nav2_amcl, over ``vlmgloc.live``.

Subscribes ``scan`` (LaserScan), ``odom`` (Odometry; or odom -> base from TF with ``odom_from_tf``),
``camera/color/image_raw/compressed`` (CompressedImage), ``camera/color/camera_info`` and
``initialpose`` (PoseWithCovarianceStamped). Publishes ``pose`` (PoseWithCovarianceStamped, latched,
like ``amcl_pose``), ``particle_cloud`` (PoseArray), ``vlmgloc/scene_text`` and ``vlmgloc/state``
(String), ``vlmgloc/status`` (String, one JSON line per scan: stamp, state, timing), and the
``map -> odom`` TF post-dated by ``transform_tolerance``. Services
``global_localization`` and ``request_nomotion_update`` (std_srvs/Empty).

Each subscriber runs in its own rospy thread; the live core is thread-safe, so the callbacks only
convert messages and call it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from vlmgloc.errors import MissingDependencyError
from vlmgloc.live import LiveLocalizer, LivePose, LiveState
from vlmgloc.ros.messages import image_bytes_of_compressed, pose_of, quaternion_xyzw, scan_of_laserscan, stamp_seconds
from vlmgloc.ros.params import NodeParams

if TYPE_CHECKING:
    from vlmgloc.ros.setup import LiveSetup

__all__ = ["import_rospy", "Ros1Node", "run_node", "DEBIAN_PACKAGES"]

SCAN_QUEUE = 10
"""Scans waiting for the filter: like amcl's message-filter queue, a burst (a slow step, a busy CPU)
is worked off in order instead of dropped; only a node slower than the scan rate for a whole second
loses the oldest ones."""

DEBIAN_PACKAGES = (
    "ros-core python3-rospy python3-tf2-ros python3-sensor-msgs python3-geometry-msgs "
    "python3-nav-msgs python3-std-srvs python3-std-msgs python3-visualization-msgs"
)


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


class Ros1Node:
    """Wires one :class:`LiveLocalizer` to ROS 1 (call after ``rospy.init_node``)."""

    def __init__(self, live: LiveLocalizer, params: NodeParams, camera: Any | None = None):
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
        self._last_state: LiveState | None = None
        self.pose_pub = rospy.Publisher("pose", PoseWithCovarianceStamped, queue_size=2, latch=True)
        self.cloud_pub = rospy.Publisher("particle_cloud", PoseArray, queue_size=2)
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
            "PoseArray": PoseArray,
            "String": String,
            "Empty": Empty,
        }
        if params.set_initial_pose:
            live.set_initial_pose(
                [params.initial_pose_x, params.initial_pose_y, params.initial_pose_a],
                np.diag([params.initial_cov_xx, params.initial_cov_yy, params.initial_cov_aa]),
            )
        self._publish_state(live.state)

    # ----------------------------------------------------------------- callbacks
    def _on_odom(self, msg: Any) -> None:
        self.live.on_odometry(stamp_seconds(msg.header.stamp), pose_of(msg.pose.pose))

    def _odom_from_tf(self, tf_buffer: Any, stamp: Any) -> None:
        import tf2_ros

        try:
            transform = tf_buffer.lookup_transform(
                self.params.odom_frame_id,
                self.params.base_frame_id,
                stamp,
                self.rospy.Duration(self.params.transform_tolerance),
            )
        except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException) as error:
            self.rospy.logwarn_throttle(5.0, f"no {self.params.odom_frame_id} -> {self.params.base_frame_id}: {error}")
            return
        self.live.on_odometry(stamp_seconds(transform.header.stamp), pose_of(transform.transform))

    def _on_scan(self, msg: Any) -> None:
        if self.tf_buffer is not None:
            self._odom_from_tf(self.tf_buffer, msg.header.stamp)
        try:
            scan = scan_of_laserscan(msg)
        except ValueError as error:
            self.rospy.logwarn_throttle(5.0, f"skipping a bad scan: {error}")
            return
        live = self.live.on_scan(stamp_seconds(msg.header.stamp), scan)
        if live is not None:
            self.publish(live, msg.header.stamp)
        else:
            self._publish_status({"stamp": stamp_seconds(msg.header.stamp), "skipped": "no odometry at this stamp"})

    def _on_image(self, msg: Any) -> None:
        data = image_bytes_of_compressed(msg)
        if data is None:
            self.rospy.logwarn_throttle(10.0, f"compressed image format '{msg.format}' is neither JPEG nor PNG")
            return
        if self.live.perceiver is not None and self.live.perceiver.annotator is not None:
            self.live.on_image(stamp_seconds(msg.header.stamp), data)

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
        self.live.set_initial_pose(pose_of(msg.pose.pose), list(msg.pose.covariance), stamp if stamp > 0 else None)
        self.rospy.loginfo("initial pose set: %s", np.round(pose_of(msg.pose.pose), 3).tolist())
        self._publish_state(self.live.state)

    def _global_localization(self, _request: Any) -> Any:
        self.live.relocalize()
        self.rospy.loginfo("global localization: particles spread over the free space")
        self._publish_state(self.live.state)
        return self._msgs["Empty"]._response_class()

    def _nomotion_update(self, _request: Any) -> Any:
        self.live.nomotion_update()
        return self._msgs["Empty"]._response_class()

    # ----------------------------------------------------------------- output
    def _publish_state(self, state: LiveState) -> None:
        if state is not self._last_state:
            self._last_state = state
            self.state_pub.publish(self._msgs["String"](data=state.value))

    def publish(self, live: LivePose, stamp: Any) -> None:
        """Pose and cloud after a filter step, scene text when one was applied, TF at every scan."""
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
            if self.cloud_pub.get_num_connections() > 0:
                from geometry_msgs.msg import Pose

                poses, _ = self.live.particle_cloud()
                cloud = self._msgs["PoseArray"]()
                cloud.header.stamp, cloud.header.frame_id = stamp, self.params.global_frame_id
                cloud.poses = [_fill_pose(Pose(), p) for p in poses]
                self.cloud_pub.publish(cloud)
        if live.semantic_applied:
            self.text_pub.publish(self._msgs["String"](data=live.scene_text))
        self._publish_state(live.state)
        self._publish_status(
            {
                "stamp": live.stamp,
                "state": live.state.value,
                "updated": live.updated,
                "particles": live.n_particles,
                "mode_weight": round(live.mode_weight, 4),
                "filter_ms": round(1e3 * live.filter_s, 3),
                "total_ms": round(1e3 * live.total_s, 3),
                "semantic_applied": live.semantic_applied,
            }
        )

    def _publish_status(self, status: dict[str, Any]) -> None:
        """One JSON line per scan on ``vlmgloc/status`` (diagnostics; replays pace themselves on it)."""
        import json

        self.status_pub.publish(self._msgs["String"](data=json.dumps(status)))

    def shutdown(self) -> None:
        for subscriber in self.subscribers:
            subscriber.unregister()
        for service in self.services:
            service.shutdown("node stopping")
        self.live.close()


def _fill_pose(pose: Any, xyt: np.ndarray) -> Any:
    pose.position.x, pose.position.y, pose.position.z = float(xyt[0]), float(xyt[1]), 0.0
    q = quaternion_xyzw(float(xyt[2]))
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = map(float, q)
    return pose


def run_node(params: NodeParams, build: Callable[[NodeParams], LiveSetup], node_name: str = "vlmgloc") -> None:
    """Start the node and block until ROS shuts it down (Ctrl-C, rosnode kill); cleans up on the way out.

    ``build(params) -> LiveSetup`` makes the live core once the private parameters (``~name``,
    e.g. from a launch file) have been merged over ``params``.
    """
    rospy = import_rospy()
    rospy.init_node(node_name)
    private = rospy.get_param("~", {})
    if private:
        params = NodeParams.from_mapping(params.model_dump() | dict(private), where=f"ROS parameters ~ of {node_name}")
    setup = build(params)
    node = Ros1Node(setup.live, params, getattr(setup.dataset, "camera", None))
    rospy.on_shutdown(node.shutdown)
    rospy.loginfo(
        "vlmgloc ready: %s -> %s, %d particles, state %s",
        params.global_frame_id,
        params.odom_frame_id,
        len(setup.live.filter.particles),
        setup.live.state.value,
    )
    rospy.spin()
