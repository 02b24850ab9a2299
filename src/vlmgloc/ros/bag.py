"""``localize-bag``: a ROS 1 / ROS 2 bag through the live core at bag time, out as a rosbag2 MCAP.

Reading uses ``rosbags``' ``AnyReader`` (ROS 1 ``.bag``, ROS 2 sqlite3 or MCAP folders, compressed
chunks included): ``nav_msgs/Odometry``, ``sensor_msgs/LaserScan`` and
``sensor_msgs/CompressedImage`` in bag order, each at its header stamp. The output is a rosbag2
folder (``metadata.yaml`` + ``NAME.mcap``) of ROS 2 Humble messages that rviz2 and Foxglove play as
they are, named as nav2_amcl names them: ``/amcl_pose``, ``/particle_cloud`` (both configurable),
``/vlmgloc/scene_text``, ``/vlmgloc/state``, ``/tf`` (``map -> odom`` post-dated like the node's, and
``odom -> base`` from the odometry, in the bag's own frames), and, latched (transient local) at the
start, ``/map`` (OccupancyGrid) and ``/vlmgloc/landmarks`` (MarkerArray).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vlmgloc.data.rosbag.decode import base_type
from vlmgloc.data.rosbag.read import MessageTally, check_bag_complete, counted_messages
from vlmgloc.data.rosbag.topics import BagTopics, TopicDetectionError, detect_topics
from vlmgloc.errors import ImportDataError, MissingDependencyError, VlmGlocError
from vlmgloc.live import LiveLocalizer, LiveObserver, LivePose
from vlmgloc.ros.messages import (
    bad_scan_line,
    image_bytes_of_compressed,
    pose_of,
    quaternion_xyzw,
    scan_of_laserscan,
    split_stamp,
    stamp_seconds,
)
from vlmgloc.ros.params import NAV2_TOPICS, NodeParams
from vlmgloc.ros.state import PublishedState

__all__ = [
    "LOCALIZE_BAG_TOPICS",
    "BagRun",
    "BagFrames",
    "McapOutput",
    "message",
    "localize_bag",
    "output_topics",
    "OUTPUT_TOPICS",
]

log = logging.getLogger(__name__)


def output_topics(pose: str = NAV2_TOPICS["pose"], cloud: str = NAV2_TOPICS["particle_cloud"]) -> dict[str, str]:
    """Topic -> ROS 2 type of the output bag, with the pose and cloud topics named ``pose`` / ``cloud``."""
    return {
        "/" + pose.lstrip("/"): "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/" + cloud.lstrip("/"): "geometry_msgs/msg/PoseArray",
        "/vlmgloc/scene_text": "std_msgs/msg/String",
        "/vlmgloc/state": "std_msgs/msg/String",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/map": "nav_msgs/msg/OccupancyGrid",
        "/vlmgloc/landmarks": "visualization_msgs/msg/MarkerArray",
    }


OUTPUT_TOPICS = output_topics()
"""The output topics with nav2_amcl's names (the default)."""
LATCHED = ("/map", "/vlmgloc/landmarks")

_DTYPES = {
    "float64": np.float64,
    "float32": np.float32,
    "int8": np.int8,
    "int16": np.int16,
    "int32": np.int32,
    "int64": np.int64,
    "uint8": np.uint8,
    "uint16": np.uint16,
    "uint32": np.uint32,
    "uint64": np.uint64,
    "byte": np.uint8,
    "char": np.uint8,
    "bool": np.bool_,
}


def _rosbags() -> Any:
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise MissingDependencyError.for_extra("rosbags", "ros") from None
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _default(typestore: Any, node: tuple[Any, Any]) -> Any:
    from rosbags.interfaces import Nodetype

    kind, detail = node
    if kind == Nodetype.BASE:
        name = detail[0]
        return "" if name == "string" else False if name == "bool" else 0.0 if name.startswith("float") else 0
    if kind == Nodetype.NAME:
        return message(typestore, detail)
    inner, size = detail
    if inner[0] == Nodetype.BASE and inner[1][0] in _DTYPES:
        return np.zeros(size if kind == Nodetype.ARRAY else 0, dtype=_DTYPES[inner[1][0]])
    return [_default(typestore, inner) for _ in range(size if kind == Nodetype.ARRAY else 0)]


def message(typestore: Any, msgtype: str, **values: Any) -> Any:
    """A ``msgtype`` message of ``typestore`` with ``values`` set and every other field at its zero value."""
    _, fields = typestore.fielddefs[msgtype]
    cls = typestore.types[msgtype]
    return cls(**{name: values[name] if name in values else _default(typestore, node) for name, node in fields})


LOCALIZE_BAG_TOPICS = BagTopics(scan="/scan", odom="/odom", image="/camera/color/image_raw/compressed")
"""The input topics ``localize-bag`` reads by default (the names of the node's subscriptions)."""

LOCALIZE_BAG_TYPES = {
    "scan": "sensor_msgs/LaserScan",
    "odom": "nav_msgs/Odometry",
    "image": "sensor_msgs/CompressedImage",
}
"""The message type ``localize-bag`` reads for each role it uses."""


@dataclass
class BagRun:
    """Counts of one ``localize_bag`` run."""

    scans: int = 0
    bad_scans: int = 0
    odometry: int = 0
    bad_odometry: int = 0
    images: int = 0
    poses: list[LivePose] = field(default_factory=list)
    written: dict[str, int] = field(default_factory=dict)
    out: Path | None = None
    frames: BagFrames | None = None


class McapOutput:
    """A rosbag2 MCAP writer for the node's topics (ROS 2 Humble message types)."""

    def __init__(
        self,
        path: Path,
        global_frame: str = "map",
        odom_frame: str = "odom",
        base_frame: str = "base_link",
        transform_tolerance_s: float = 1.0,
        topics: dict[str, str] | None = None,
    ):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.ts = _rosbags()
        self.path = Path(path)
        self.frames = (global_frame, odom_frame, base_frame)
        self.tolerance_s = transform_tolerance_s
        self.topics = dict(topics or OUTPUT_TOPICS)
        self.pose_topic, self.cloud_topic = list(self.topics)[:2]
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {
            topic: self.writer.add_connection(topic, msgtype, typestore=self.ts, offered_qos_profiles=_qos(topic))
            for topic, msgtype in self.topics.items()
        }
        self.counts = {topic: 0 for topic in self.topics}

    def _m(self, msgtype: str, **values: Any) -> Any:
        return message(self.ts, msgtype, **values)

    def _header(self, stamp: float, frame: str) -> Any:
        sec, nsec = split_stamp(stamp)
        return self._m(
            "std_msgs/msg/Header", stamp=self._m("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec), frame_id=frame
        )

    def _pose(self, xyt: Any) -> Any:
        q = quaternion_xyzw(float(xyt[2]))
        return self._m(
            "geometry_msgs/msg/Pose",
            position=self._m("geometry_msgs/msg/Point", x=float(xyt[0]), y=float(xyt[1]), z=0.0),
            orientation=self._m(
                "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        )

    def _transform(self, stamp: float, parent: str, child: str, xyt: Any) -> Any:
        q = quaternion_xyzw(float(xyt[2]))
        return self._m(
            "geometry_msgs/msg/TransformStamped",
            header=self._header(stamp, parent),
            child_frame_id=child,
            transform=self._m(
                "geometry_msgs/msg/Transform",
                translation=self._m("geometry_msgs/msg/Vector3", x=float(xyt[0]), y=float(xyt[1]), z=0.0),
                rotation=self._m(
                    "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                ),
            ),
        )

    def write(self, topic: str, stamp: float, msg: Any) -> None:
        data = self.ts.serialize_cdr(msg, self.topics[topic])
        self.writer.write(self.connections[topic], int(round(stamp * 1e9)), data)
        self.counts[topic] += 1

    def write_map(self, occupancy_map: Any, stamp: float) -> None:
        """``/map`` as an OccupancyGrid (row 0 = lowest y, as ROS stores it)."""
        grid = np.asarray(occupancy_map.grid, dtype=np.int8)
        height, width = grid.shape
        origin = getattr(occupancy_map, "origin", (0.0, 0.0, 0.0))
        info = self._m(
            "nav_msgs/msg/MapMetaData",
            resolution=float(occupancy_map.resolution),
            width=width,
            height=height,
            origin=self._pose(origin),
        )
        self.write(
            "/map",
            stamp,
            self._m(
                "nav_msgs/msg/OccupancyGrid",
                header=self._header(stamp, self.frames[0]),
                info=info,
                data=grid.reshape(-1).copy(),
            ),
        )

    def write_landmarks(self, landmarks: list[Any], stamp: float) -> None:
        """``/vlmgloc/landmarks``: a sphere and a text label per fused landmark of the semantic map."""
        markers = []
        header = self._header(stamp, self.frames[0])
        colors = {"S": (0.2, 0.6, 1.0), "QS": (1.0, 0.6, 0.1)}
        for lm in landmarks:
            r, g, b = colors.get(lm.perm or "", (0.3, 0.8, 0.3))
            color = self._m("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=0.9)
            pose = self._pose((lm.x, lm.y, 0.0))
            markers.append(
                self._m(
                    "visualization_msgs/msg/Marker",
                    header=header,
                    ns="landmarks",
                    id=int(lm.id),
                    type=2,
                    action=0,
                    pose=pose,
                    color=color,
                    scale=self._m("geometry_msgs/msg/Vector3", x=0.25, y=0.25, z=0.25),
                )
            )
            markers.append(
                self._m(
                    "visualization_msgs/msg/Marker",
                    header=header,
                    ns="labels",
                    id=int(lm.id),
                    type=9,
                    action=0,
                    pose=self._pose((lm.x, lm.y + 0.3, 0.0)),
                    color=color,
                    scale=self._m("geometry_msgs/msg/Vector3", x=0.0, y=0.0, z=0.2),
                    text=lm.label,
                )
            )
        self.write("/vlmgloc/landmarks", stamp, self._m("visualization_msgs/msg/MarkerArray", markers=markers))

    def write_pose(self, live: LivePose, cloud: np.ndarray | None, state: str | None) -> None:
        """One scan's answer: TF always (odom -> base; map -> odom once known), pose and cloud after a
        step, ``state`` when the published state changes."""
        stamp = live.stamp
        global_frame, odom_frame, base_frame = self.frames
        transforms = [self._transform(stamp, odom_frame, base_frame, live.odom)]
        if live.map_to_odom is not None:
            transforms.append(self._transform(stamp + self.tolerance_s, global_frame, odom_frame, live.map_to_odom))
        self.write("/tf", stamp, self._m("tf2_msgs/msg/TFMessage", transforms=transforms))
        if live.updated and live.pose is not None and live.covariance is not None:
            pose = self._m(
                "geometry_msgs/msg/PoseWithCovariance",
                pose=self._pose(live.pose),
                covariance=np.asarray(live.covariance_6x6(), dtype=np.float64),
            )
            self.write(
                self.pose_topic,
                stamp,
                self._m(
                    "geometry_msgs/msg/PoseWithCovarianceStamped", header=self._header(stamp, global_frame), pose=pose
                ),
            )
        if live.updated and cloud is not None:
            self.write(
                self.cloud_topic,
                stamp,
                self._m(
                    "geometry_msgs/msg/PoseArray",
                    header=self._header(stamp, global_frame),
                    poses=[self._pose(p) for p in cloud],
                ),
            )
        if live.semantic_applied:
            self.write("/vlmgloc/scene_text", stamp, self._m("std_msgs/msg/String", data=live.scene_text))
        if state is not None:
            self.write("/vlmgloc/state", stamp, self._m("std_msgs/msg/String", data=state))

    def close(self) -> None:
        self.writer.close()


def _qos(topic: str) -> list[Any]:
    """Transient local (latched) for the map and the landmarks, volatile otherwise."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    durability = QosDurability.TRANSIENT_LOCAL if topic in LATCHED else QosDurability.VOLATILE
    forever = QosTime(sec=0, nsec=0)  # rosbag2's 'infinite' default
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=1 if topic in LATCHED else 10,
            reliability=QosReliability.RELIABLE,
            durability=durability,
            deadline=forever,
            lifespan=forever,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=forever,
            avoid_ros_namespace_conventions=False,
        )
    ]


ROLE_NAMES = {"scan": "scan", "odom": "odometry", "image": "compressed image"}


def _connections(reader: Any, wanted: str, path: Path, role: str, required: bool) -> list[Any]:
    names = {wanted, "/" + wanted.lstrip("/"), wanted.lstrip("/")}
    connections = [c for c in reader.connections if c.topic in names]
    if required and not connections:
        have = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})) or "nothing"
        raise ImportDataError(f"the bag has no {ROLE_NAMES[role]} topic '{wanted}' (it has: {have})", path=path)
    expected = LOCALIZE_BAG_TYPES[role]
    wrong = sorted({f"{c.topic} ({c.msgtype})" for c in connections if base_type(c.msgtype) != expected})
    if wrong:
        raise ImportDataError(
            f"the {ROLE_NAMES[role]} topic {', '.join(wrong)} is not a {expected}, which localize-bag reads",
            path=path,
        )
    return connections


def resolve_topics(reader: Any, requested: BagTopics, path: Path) -> dict[str, list[Any]]:
    """Role -> connections of the scan, odometry and image topics of ``requested``.

    A role left None is detected by message type; the image may be ``"none"`` (off). A scan or odometry
    topic the bag lacks, or a topic of another type than localize-bag reads, is an error.
    """
    types = {c.topic: c.msgtype for c in reader.connections if base_type(c.msgtype) in LOCALIZE_BAG_TYPES.values()}
    try:
        topics = detect_topics(types, BagTopics(scan=requested.scan, odom=requested.odom, image=requested.image))
    except TopicDetectionError as error:
        raise ImportDataError(str(error), path=path) from None
    resolved: dict[str, list[Any]] = {}
    for role in LOCALIZE_BAG_TYPES:
        topic = getattr(topics, role)
        required = role != "image"
        if topic is None and required:
            raise ImportDataError(f"the bag has no {LOCALIZE_BAG_TYPES[role]} topic for the {role}", path=path)
        resolved[role] = [] if topic is None else _connections(reader, topic, path, role, required)
    return resolved


@dataclass(frozen=True)
class BagFrames:
    """The frames ``localize-bag`` writes, and how they were decided (``notes``: warnings to show)."""

    global_frame: str
    odom_frame: str
    base_frame: str
    source: str
    notes: tuple[str, ...] = ()


TF_TOPICS = ("/tf", "tf")
TF_MESSAGES_SEARCHED = 200
"""How many /tf messages are searched for the odom -> base edge when the odometry does not name its child."""


def bag_frames(reader: Any, odoms: list[Any], params: NodeParams, where: Path) -> BagFrames:
    """The odom and base frames of the bag's odometry (``header.frame_id``, ``child_frame_id``; else the
    bag's ``/tf`` edge out of the odom frame), else the node parameters'. An explicit parameter that
    disagrees with the bag is reported in ``notes``; the bag's frames are written, so the output's
    ``odom -> base`` is the edge of the bag's own TF tree."""
    odom_frame = base_frame = ""
    for connection, _, raw in counted_messages(reader, odoms, MessageTally.of(odoms)):  # damage: see check_bag_complete
        msg = reader.deserialize(raw, connection.msgtype)
        odom_frame, base_frame = msg.header.frame_id.lstrip("/"), msg.child_frame_id.lstrip("/")
        break
    source = "the bag's odometry"
    if odom_frame and not base_frame:
        tf = [c for c in reader.connections if c.topic in TF_TOPICS]
        for i, (connection, _, raw) in enumerate(counted_messages(reader, tf, MessageTally.of(tf))):
            edges = reader.deserialize(raw, connection.msgtype).transforms
            child = next(
                (t.child_frame_id.lstrip("/") for t in edges if t.header.frame_id.lstrip("/") == odom_frame), ""
            )
            if child or i >= TF_MESSAGES_SEARCHED:
                base_frame, source = child, "the bag's /tf"
                break
    explicit = params.model_fields_set
    notes = []
    chosen = {}
    for name, found in (("odom_frame_id", odom_frame), ("base_frame_id", base_frame)):
        configured = getattr(params, name)
        if not found:
            chosen[name] = configured
            continue
        chosen[name] = found
        if name in explicit and configured != found:
            notes.append(
                f"{where}: the bag's frames say {name} '{found}' ({source}), the parameters say '{configured}': "
                f"writing '{found}', so the output's odom -> base joins the bag's own TF tree"
            )
    return BagFrames(
        params.global_frame_id,
        chosen["odom_frame_id"],
        chosen["base_frame_id"],
        source if odom_frame else "the node parameters",
        tuple(notes),
    )


def localize_bag(
    bags: list[Path],
    live: LiveLocalizer,
    out: Path,
    topics: BagTopics = LOCALIZE_BAG_TOPICS,
    occupancy_map: Any | None = None,
    landmarks: list[Any] | None = None,
    cloud_every: int = 5,
    params: NodeParams | None = None,
    on_pose: Callable[[LivePose], None] | None = None,
    allow_partial: bool = False,
    observers: Sequence[LiveObserver] = (),
) -> BagRun:
    """Run ``live`` over the bag at bag time and write the answers into the rosbag2 MCAP folder ``out``.

    Args:
        bags: one ROS 2 bag folder, or ROS 1 ``.bag`` files (split bags in order).
        live: a LiveLocalizer in inline mode (``threaded=False``): VLM answers are bag-time events.
        out: the output bag folder (must not exist); the MCAP inside is named after it.
        topics: the scan, odometry and compressed-image topics (None: detected by type; image ``"none"``: off).
        cloud_every: write the particle cloud every N filter steps (0: never).
        params: the node parameters (frames, output topic names, transform tolerance, state hysteresis).
        on_pose: called with every LivePose (a progress bar, a warning).
        observers: told each scan and image before ``live`` gets it, and each answer (a viewer).
        allow_partial: go on with what can be read of a damaged bag (checked against the bag's own
            message counts before anything is written; over 1 % lost is an error otherwise).
    """
    params = params if params is not None else NodeParams()
    from rosbags.highlevel import AnyReader

    _rosbags()
    if Path(out).exists():
        raise ImportDataError("the output bag folder exists already (choose a new --out)", path=out)
    try:
        reader_cm = AnyReader([Path(b) for b in bags])
        reader = reader_cm.__enter__()
    except Exception as error:  # rosbags raises its own error types for unreadable bags
        raise ImportDataError(f"cannot read the bag: {error}", path=bags[0]) from None
    run = BagRun(out=Path(out))
    output = None
    detach = [live.add_observer(observer) for observer in observers]
    try:
        connections = resolve_topics(reader, topics, bags[0])
        scans, odoms, images = connections["scan"], connections["odom"], connections["image"]
        kinds = {c.id: "scan" for c in scans} | {c.id: "odom" for c in odoms} | {c.id: "image" for c in images}
        wanted = scans + odoms + images
        tally = check_bag_complete(reader, wanted, bags[0], allow_partial)
        run.frames = bag_frames(reader, odoms, params, bags[0])
        for note in run.frames.notes:
            log.warning("%s", note)
        output = McapOutput(
            Path(out),
            run.frames.global_frame,
            run.frames.odom_frame,
            run.frames.base_frame,
            transform_tolerance_s=params.transform_tolerance,
            topics=output_topics(params.topic("pose", NAV2_TOPICS), params.topic("particle_cloud", NAV2_TOPICS)),
        )
        start = reader.start_time * 1e-9
        if occupancy_map is not None:
            output.write_map(occupancy_map, start)
        if landmarks:
            output.write_landmarks(landmarks, start)
        state = PublishedState(params.state_hold_updates)
        steps = 0
        for connection, bag_ns, raw in counted_messages(reader, wanted, MessageTally(tally.expected)):
            msg: Any = reader.deserialize(raw, connection.msgtype)  # a LaserScan, Odometry or CompressedImage
            stamp = stamp_seconds(msg.header.stamp) or bag_ns * 1e-9
            kind = kinds[connection.id]
            if kind == "odom":
                try:
                    live.on_odometry(stamp, pose_of(msg.pose.pose))
                except (ValueError, VlmGlocError) as error:  # a zero quaternion, a NaN
                    run.bad_odometry += 1
                    if run.bad_odometry == 1:
                        log.warning("%s: skipping odometry at %.3f s: %s", bags[0], stamp, error)
                    continue
                run.odometry += 1
            elif kind == "image":
                data = image_bytes_of_compressed(msg)
                if data is not None and live.perceiver is not None and live.perceiver.annotator is not None:
                    for observer in observers:
                        observer.on_image(stamp, data)
                    live.on_image(stamp, data)
                run.images += 1
            else:
                run.scans += 1
                try:
                    scan = scan_of_laserscan(msg)
                except ValueError as error:  # pydantic's ValidationError is one
                    run.bad_scans += 1
                    if run.bad_scans == 1:
                        log.warning("%s: %s", bags[0], bad_scan_line(stamp, error))
                    continue
                for observer in observers:
                    observer.on_scan(stamp, scan)
                pose = live.on_scan(stamp, scan)
                if pose is None:
                    continue
                steps += int(pose.updated)
                cloud = None
                if pose.updated and cloud_every and steps % cloud_every == 1 % cloud_every:
                    cloud = live.particle_cloud()[0]
                changed = state.observe(pose.state, pose.updated)
                output.write_pose(pose, cloud, None if changed is None else changed.value)
                run.poses.append(pose)
                if on_pose is not None:
                    on_pose(pose)
    finally:
        for remove in detach:
            remove()
        if output is not None:
            output.close()
            run.written = dict(output.counts)
        reader_cm.__exit__(None, None, None)
    return run
