"""Reading a bag: opening it, resolving the topics of each role, and the first pass over its messages.

The first pass keeps everything but the pixels: stamps (header, corrected by ``--time-offset``) and
receive times per role, scans, odometry and ground-truth poses, the tf tree, camera infos and image sizes.

A damaged bag (a corrupt MCAP chunk, garbage in a ROS 1 bag) is read by ``rosbags`` up to the damage,
silently, or ends in an exception. :func:`counted_messages` reads through a :class:`MessageTally`
that compares what was read with the bag's own counts (rosbag2 ``metadata.yaml`` / MCAP statistics,
ROS 1 chunk index) and says per topic what was lost; more than :data:`MAX_LOST_SHARE` of the
messages lost is an error unless the user accepts a partial bag (``--allow-partial-bag``).
"""

from __future__ import annotations

import io
import logging
from collections import Counter
from collections.abc import Iterator
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.contract import CameraModel
from vlmgloc.data.rosbag.decode import (
    base_type,
    camera_from_info,
    check_depth,
    check_image,
    decode_compressed_image,
    laserscan_to_scan,
    odometry_pose,
    pointcloud_to_scan,
    stamp_ns,
)
from vlmgloc.data.rosbag.options import BagImportOptions
from vlmgloc.data.rosbag.tf import TfTree, Transform, strip_frame
from vlmgloc.data.rosbag.topics import ACCEPTED, BagTopics, TopicDetectionError, camera_info_for, detect_topics
from vlmgloc.errors import ImportDataError, MissingDependencyError, VlmGlocError
from vlmgloc.geometry import quaternion_to_yaw

__all__ = [
    "Stream",
    "FirstPass",
    "MessageTally",
    "MAX_LOST_SHARE",
    "bag_label",
    "open_reader",
    "resolve_topics",
    "read_first_pass",
    "counted_messages",
    "check_bag_complete",
]

log = logging.getLogger(__name__)

MAX_LOST_SHARE = 0.01
"""More than this share of the wanted messages missing from a bag is an error (without ``allow_partial``)."""


@dataclass
class MessageTally:
    """Messages read per topic against the bag's own counts, and the read error that ended a pass early."""

    expected: dict[str, int]
    read: Counter[str] = field(default_factory=Counter)
    error: str | None = None

    @classmethod
    def of(cls, connections: SequenceType[Any]) -> MessageTally:
        expected: Counter[str] = Counter()
        for connection in connections:
            expected[connection.topic] += int(getattr(connection, "msgcount", 0) or 0)
        return cls(dict(expected))

    def lost(self) -> dict[str, int]:
        """Topic -> messages the bag's index counts that were not read (topics with none lost left out)."""
        return {t: n - self.read[t] for t, n in sorted(self.expected.items()) if n > self.read[t]}

    def describe(self) -> str:
        parts = [f"{t}: {n} of {self.expected[t]} lost" for t, n in self.lost().items()]
        read, total = sum(self.read.values()), sum(self.expected.values())
        ended = f"; reading stopped at: {self.error}" if self.error else ""
        return f"the bag is damaged: read {read} of the {total} messages its index counts ({'; '.join(parts)}){ended}"

    def check(self, label: Path, allow_partial: bool) -> None:
        """Warn about lost messages; raise past :data:`MAX_LOST_SHARE` unless ``allow_partial``."""
        lost = sum(self.lost().values())
        if lost == 0 and self.error is None:
            return
        total = max(sum(self.expected.values()), 1)
        if lost > MAX_LOST_SHARE * total and not allow_partial:
            raise ImportDataError(f"{self.describe()}; pass --allow-partial-bag to use what could be read", path=label)
        log.warning("%s: %s; going on with what was read", label, self.describe())


def counted_messages(reader: Any, connections: SequenceType[Any], tally: MessageTally) -> Iterator[Any]:
    """``reader.messages(connections=...)``, counted into ``tally``; a read error ends it (kept in the tally)."""
    messages = iter(reader.messages(connections=list(connections)))
    while True:
        try:
            item = next(messages)
        except StopIteration:
            return
        except Exception as error:  # rosbags raises ReaderError, ValueError, OverflowError... on damaged data
            tally.error = f"{type(error).__name__}: {error}"
            return
        tally.read[item[0].topic] += 1
        yield item


def check_bag_complete(reader: Any, connections: SequenceType[Any], label: Path, allow_partial: bool) -> MessageTally:
    """Read the ``connections``' messages once without decoding them and :meth:`MessageTally.check` the count
    (before any work, for a reader that cannot undo what it did with the first messages)."""
    tally = MessageTally.of(connections)
    for _ in counted_messages(reader, connections, tally):
        pass
    tally.check(label, allow_partial)
    return tally


@dataclass
class Stream:
    """One role's messages from the first pass: stamps (header, corrected) and receive times."""

    topic: str
    t: list[float] = field(default_factory=list)
    receive: list[float] = field(default_factory=list)
    stamped: list[bool] = field(default_factory=list)
    frame_id: str | None = None
    items: list[Any] = field(default_factory=list)

    def times(self) -> NDArray[np.float64]:
        return np.asarray(self.t, dtype=np.float64)

    def period(self) -> float | None:
        t = np.unique(self.times())
        return float(np.median(np.diff(t))) if len(t) > 1 else None


@dataclass
class FirstPass:
    streams: dict[str, Stream] = field(default_factory=dict)
    tree: TfTree = field(default_factory=TfTree)
    tf_lag: list[float] = field(default_factory=list)
    cameras: dict[str, tuple[CameraModel, str | None]] = field(default_factory=dict)
    image_sizes: Counter[tuple[int, int]] = field(default_factory=Counter)
    depth_sizes: Counter[tuple[int, int]] = field(default_factory=Counter)
    odom_child: str | None = None
    depth_info: str | None = None


def _rosbags() -> Any:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise MissingDependencyError.for_extra("rosbags", "ros") from None
    return AnyReader, Stores, get_typestore


def bag_label(paths: SequenceType[Path]) -> Path:
    return paths[0] if len(paths) == 1 else Path(", ".join(str(p) for p in paths))


def _describe_topics(reader: Any) -> str:
    items = [f"{name} ({info.msgtype}, {info.msgcount} msgs)" for name, info in sorted(reader.topics.items())]
    return "; ".join(items) or "no topics"


def open_reader(paths: list[Path], label: Path) -> Any:
    AnyReader, Stores, get_typestore = _rosbags()
    for path in paths:
        if not path.exists():
            raise ImportDataError("bag not found", path=path)
    is2 = any(p.suffix != ".bag" for p in paths)
    if is2 and len(paths) > 1:
        raise ImportDataError("several bags can only be read together when they are ROS1 .bag files", path=label)
    store = get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)
    try:
        reader = AnyReader(paths, default_typestore=store)
        reader.open()
    except VlmGlocError:
        raise
    except Exception as error:  # rosbags raises its own errors, OSError, or ValueError for bad files
        raise ImportDataError(f"cannot open bag: {error}", path=label) from None
    if reader.message_count == 0:
        reader.close()
        raise ImportDataError("bag is empty (no messages)", path=label)
    return reader


def resolve_topics(reader: Any, requested: BagTopics, label: Path) -> tuple[BagTopics, list[str]]:
    """Detect the unset roles, then check every used topic exists with an accepted type and has messages."""
    types = {name: info.msgtype for name, info in reader.topics.items()}
    try:
        topics = detect_topics(types, requested)
    except TopicDetectionError as error:
        raise ImportDataError(str(error), path=label) from None
    detected = [role for role, topic in topics.used().items() if getattr(requested, role) is None]
    for role, topic in topics.used().items():
        flag = f"--{role.replace('_', '-')}-topic"
        if topic not in reader.topics:
            raise ImportDataError(
                f"topic '{topic}' ({flag}) is not in the bag; it has: {_describe_topics(reader)}", path=label
            )
        kind = base_type(reader.topics[topic].msgtype)
        if kind not in ACCEPTED[role]:
            raise ImportDataError(
                f"topic '{topic}' has type {kind}, but {role} needs {' or '.join(ACCEPTED[role])}", path=label
            )
        if reader.topics[topic].msgcount == 0:
            raise ImportDataError(f"topic '{topic}' has no messages", path=label)
    if topics.odom is None:
        raise ImportDataError(
            f"no odometry: the bag has no nav_msgs/Odometry topic and no /tf; it has: {_describe_topics(reader)}",
            path=label,
        )
    if topics.image is None and topics.scan is None and topics.pointcloud is None and topics.depth is None:
        raise ImportDataError(
            "nothing to make frames from: no image, scan, point cloud or depth topic; it has: "
            f"{_describe_topics(reader)}",
            path=label,
        )
    if topics.scan is not None and topics.pointcloud is not None:
        raise ImportDataError("give either --scan-topic or --pointcloud-topic, not both", path=label)
    if (topics.image is not None or topics.depth is not None) and topics.camera_info is None:
        raise ImportDataError("images need intrinsics: give --camera-info-topic (sensor_msgs/CameraInfo)", path=label)
    return topics, detected


def read_first_pass(reader: Any, topics: BagTopics, options: BagImportOptions, label: Path) -> FirstPass:
    """Everything but the pixels: stamps, scans, odometry, ground-truth poses, tf, camera info, image sizes."""
    out = FirstPass()
    role_of: dict[str, str] = {topic: role for role, topic in topics.used().items()}
    infos = [t for t, i in reader.topics.items() if base_type(i.msgtype) == "sensor_msgs/CameraInfo"]
    if topics.depth is not None:
        depth_info = camera_info_for(topics.depth, infos)
        if depth_info is not None and depth_info not in role_of:
            role_of[depth_info] = "depth_info"
            out.depth_info = depth_info
    for name in reader.topics:
        if strip_frame(name) in ("tf", "tf_static") and name not in role_of:
            role_of[name] = "tf"
    wanted = [c for c in reader.connections if c.topic in role_of]
    offsets = dict(options.time_offsets)
    tally = MessageTally.of(wanted)
    for connection, bag_ns, raw in counted_messages(reader, wanted, tally):
        role = role_of[connection.topic]
        try:
            msg = reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise ImportDataError(
                f"cannot decode a {connection.msgtype} message on '{connection.topic}': {error}", path=label
            ) from None
        offset = offsets.get(connection.topic, 0.0)
        try:
            if role in ("tf", "odom") and base_type(connection.msgtype) == "tf2_msgs/TFMessage":
                static = strip_frame(connection.topic) == "tf_static"
                for transform in msg.transforms:
                    t = stamp_ns(transform, bag_ns) * 1e-9 + offset
                    if not static:
                        out.tf_lag.append(bag_ns * 1e-9 - t)
                    out.tree.add(
                        transform.header.frame_id,
                        transform.child_frame_id,
                        Transform.from_msg(transform.transform),
                        None if static else t,
                    )
                continue
            if role in ("camera_info", "depth_info"):
                if connection.topic not in out.cameras:
                    out.cameras[connection.topic] = (camera_from_info(msg), getattr(msg.header, "frame_id", None))
                continue
            stream = out.streams.setdefault(role, Stream(connection.topic))
            header_ns = stamp_ns(msg, 0)
            stream.stamped.append(header_ns > 0)
            stream.t.append((header_ns if header_ns > 0 else bag_ns) * 1e-9 + offset)
            stream.receive.append(bag_ns * 1e-9)
            if stream.frame_id is None and getattr(msg, "header", None) is not None:
                stream.frame_id = strip_frame(msg.header.frame_id) or None
            _read_item(role, msg, stream, out, options)
        except ValueError as error:
            raise ImportDataError(f"topic '{connection.topic}': {error}", path=label) from None
    tally.check(label, options.allow_partial)
    return out


def _image_size(msg: Any) -> tuple[int, int]:
    if not hasattr(msg, "format"):
        return int(msg.width), int(msg.height)
    from PIL import Image

    _, data = decode_compressed_image(msg)
    with Image.open(io.BytesIO(data)) as image:
        return image.size


def _read_item(role: str, msg: Any, stream: Stream, out: FirstPass, options: BagImportOptions) -> None:
    if role == "image":
        check_image(msg)
        out.image_sizes[_image_size(msg)] += 1
    elif role == "depth":
        check_depth(msg)
        if not hasattr(msg, "format"):
            out.depth_sizes[(int(msg.width), int(msg.height))] += 1
    elif role == "scan":
        stream.items.append(laserscan_to_scan(msg))
    elif role == "pointcloud":
        stream.items.append(pointcloud_to_scan(msg, options.cloud))
    elif role in ("odom", "gt"):
        if not hasattr(msg.pose, "pose"):  # PoseStamped; PoseWithCovarianceStamped and Odometry nest a pose
            p, q = msg.pose.position, msg.pose.orientation
            stream.items.append((float(p.x), float(p.y), float(quaternion_to_yaw([q.x, q.y, q.z, q.w]))))
        else:
            stream.items.append(odometry_pose(msg))
        child = str(getattr(msg, "child_frame_id", "") or "")
        if role == "odom" and out.odom_child is None and child:
            out.odom_child = strip_frame(child)
