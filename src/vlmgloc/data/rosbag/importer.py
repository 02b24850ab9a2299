"""A ROS1 / ROS2 bag -> one sequence of a dataset (new or existing), with the ``rosbags`` package.

The steps of :func:`import_bag`, each its own function below:

1. **target**: the dataset in ``out`` is opened when it exists (the bag becomes one more sequence; a
   name clash is an error unless ``replace``) or created from ``map_yaml``;
2. **topics**: roles left unset are detected by message type (:mod:`.topics`);
3. **first pass**: stamps, scans, odometry, tf, camera info and image sizes (pixels are not decoded);
4. **clocks**: each topic's header stamps against the bag's receive times; a topic whose lag differs
   from the others' median by more than ``clock_warning_s`` is warned about (``time_offsets`` corrects);
5. **extrinsics**: the laser and camera mounts in the base frame from tf (``/tf_static``);
6. **sync**: frames follow the reference stream (images, else scans, else depth); each takes the
   nearest scan and depth image within half the slower of the two periods (or ``sync_tolerance_s``)
   and odometry interpolated at its stamp; a scan taken at another time gets the robot's motion
   between the two stamps folded into its ``mount``; every dropped frame is counted with its reason;
7. **second pass**: the chosen images and depth images are written (and depth -> scan when asked);
8. **ground truth** from a TUM file, a pose topic or a tf chain, interpolated at the frame stamps;
9. **write**: frames into a temporary folder renamed into place, then ``dataset.yaml``.
"""

from __future__ import annotations

import io
import logging
import math
import shutil
from collections import Counter
from collections.abc import Mapping
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.contract import CameraModel, DatasetInfo, Extrinsics, SensorMount
from vlmgloc.data.dataset import DATASET_FILE, Dataset, write_dataset_info, write_frames
from vlmgloc.data.depth_scan import DepthSlice, depth_to_scan
from vlmgloc.data.rosbag.decode import (
    CloudSlice,
    base_type,
    camera_from_info,
    check_depth,
    check_image,
    decode_compressed_image,
    decode_depth,
    decode_image,
    laserscan_to_scan,
    odometry_pose,
    pointcloud_to_scan,
    stamp_ns,
)
from vlmgloc.data.rosbag.sync import find_gaps, interpolate_poses, nearest_within
from vlmgloc.data.rosbag.tf import OPTICAL_IN_BODY, TfTree, Transform, strip_frame
from vlmgloc.data.rosbag.topics import ACCEPTED, OFF, BagTopics, TopicDetectionError, camera_info_for, detect_topics
from vlmgloc.data.tum import read_tum
from vlmgloc.errors import DatasetError, ImportDataError, MissingDependencyError, VlmGlocError
from vlmgloc.geometry import quaternion_to_yaw, se2_compose, se2_relative
from vlmgloc.maps import OccupancyMap, load_map, save_map

__all__ = ["BagTopics", "BagImportOptions", "BagImportSummary", "import_bag", "parse_time_offsets"]

log = logging.getLogger(__name__)

NO_IMAGE_CAMERA: dict[str, Any] = {"hfov_deg": 60.0, "width": 640, "height": 480, "max_range_m": 10.0}
"""The contract needs a camera block; a bag without images gets this nominal one."""

FALLBACK_PERIOD_S = 0.1
"""The period assumed for a stream with a single message (its rate cannot be measured)."""

MOUNT_TOLERANCE = 1e-3
"""Two mounts (m, rad) or intrinsics (relative) closer than this are the same."""


@dataclass(frozen=True)
class BagImportOptions:
    """How frames are selected and where they go.

    Attributes:
        every: keep every Nth synchronized frame.
        sync_tolerance_s: max stamp difference of paired messages (None: half the slower period of each pair).
        max_gap_s: gaps longer than this are warned about and never interpolated across.
        cloud: point cloud -> scan slice; depth_slice: depth image -> scan slice.
        scan_from_depth: make the scan from the depth images even when a scan topic exists.
        camera_max_range_m: ``camera.max_range_m`` (None: the existing dataset's, else 10 m).
        sequence, kind, name, domain: the sequence name (default: the bag's), ``mapping``/``test`` (None:
            mapping when the dataset has no mapping sequence yet), dataset name and domain (new datasets).
        replace: overwrite a sequence of the same name.
        time_offsets: topic -> seconds added to its header stamps.
        gt_frames: ``(map_frame, base_frame)`` for ground truth from the tf chain.
        clock_warning_s: warn about a topic whose clock lag differs from the others' by more than this.
    """

    every: int = 1
    sync_tolerance_s: float | None = None
    max_gap_s: float = 1.0
    cloud: CloudSlice = CloudSlice()
    depth_slice: DepthSlice = DepthSlice()
    scan_from_depth: bool = False
    camera_max_range_m: float | None = None
    sequence: str | None = None
    kind: str | None = None
    name: str | None = None
    domain: str | None = None
    replace: bool = False
    time_offsets: Mapping[str, float] = field(default_factory=dict)
    gt_frames: tuple[str, str] | None = None
    clock_warning_s: float = 0.1


def parse_time_offsets(values: SequenceType[str]) -> dict[str, float]:
    """``["/camera/image=-0.3", ...]`` -> ``{"/camera/image": -0.3}`` (ImportDataError on a bad item)."""
    out: dict[str, float] = {}
    for value in values:
        topic, sep, seconds = value.rpartition("=")
        try:
            offset = float(seconds)
        except ValueError:
            offset = math.nan
        if not sep or not topic or not math.isfinite(offset):
            raise ImportDataError(f"--time-offset wants TOPIC=SECONDS (e.g. /camera/image=-0.3), got '{value}'")
        out[topic] = offset
    return out


@dataclass
class BagImportSummary:
    """What :func:`import_bag` read, decided and wrote (``lines()`` is what the CLI prints)."""

    dataset: Dataset
    sequence: str
    kind: str
    kind_reason: str
    bags: list[Path]
    topics: dict[str, str]
    detected: list[str]
    reference: str
    candidates: int
    written: int
    dropped: Counter
    gaps: list[str]
    camera: CameraModel
    duration_s: float
    tolerances: dict[str, float] = field(default_factory=dict)
    rates_hz: dict[str, float] = field(default_factory=dict)
    clock: list[str] = field(default_factory=list)
    extrinsics: list[str] = field(default_factory=list)
    action: str = "created"

    def lines(self) -> list[str]:
        used = ", ".join(f"{k} {v}" + (" (detected)" if k in self.detected else "") for k, v in self.topics.items())
        rates = ", ".join(f"{k} {hz:.1f} Hz" for k, hz in self.rates_hz.items())
        out = [f"{', '.join(b.name for b in self.bags)}: {used}"]
        if rates:
            out.append(f"rates: {rates}")
        if self.tolerances:
            out.append("sync: " + ", ".join(f"{k} within {t:.3f} s" for k, t in self.tolerances.items()))
        out.extend(self.clock)
        out.extend(self.extrinsics)
        out.append(f"{self.written} of {self.candidates} {self.reference} frames written to {self.kind} sequence "
                   f"'{self.sequence}' ({self.duration_s:.1f} s; kind {self.kind_reason}; dataset {self.action})")
        if self.dropped:
            out.append("dropped: " + ", ".join(f"{n} {why}" for why, n in self.dropped.most_common()))
        out.extend(self.gaps)
        c = self.camera
        out.append(f"camera: {c.width}x{c.height}, fx {c.fx:.1f}, fy {c.fy:.1f}, cx {c.cx:.1f}, cy {c.cy:.1f}, "
                   f"hfov {c.hfov_deg:.1f} deg, max range {c.max_range_m:g} m")
        return out


# ------------------------------------------------------------------ reading the bag

@dataclass
class _Stream:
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
class _FirstPass:
    streams: dict[str, _Stream] = field(default_factory=dict)
    tree: TfTree = field(default_factory=TfTree)
    tf_lag: list[float] = field(default_factory=list)
    cameras: dict[str, tuple[CameraModel, str | None]] = field(default_factory=dict)
    image_sizes: Counter = field(default_factory=Counter)
    depth_sizes: Counter = field(default_factory=Counter)
    odom_child: str | None = None
    depth_info: str | None = None


def _rosbags() -> Any:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise MissingDependencyError.for_extra("rosbags", "ros") from None
    return AnyReader, Stores, get_typestore


def _bag_label(paths: SequenceType[Path]) -> Path:
    return paths[0] if len(paths) == 1 else Path(", ".join(str(p) for p in paths))


def _describe_topics(reader: Any) -> str:
    items = [f"{name} ({info.msgtype}, {info.msgcount} msgs)" for name, info in sorted(reader.topics.items())]
    return "; ".join(items) or "no topics"


def _open_reader(paths: list[Path], label: Path) -> Any:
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


def _resolve_topics(reader: Any, requested: BagTopics, label: Path) -> tuple[BagTopics, list[str]]:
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
            raise ImportDataError(f"topic '{topic}' ({flag}) is not in the bag; it has: {_describe_topics(reader)}",
                                  path=label)
        kind = base_type(reader.topics[topic].msgtype)
        if kind not in ACCEPTED[role]:
            raise ImportDataError(f"topic '{topic}' has type {kind}, but {role} needs {' or '.join(ACCEPTED[role])}",
                                  path=label)
        if reader.topics[topic].msgcount == 0:
            raise ImportDataError(f"topic '{topic}' has no messages", path=label)
    if topics.odom is None:
        raise ImportDataError("no odometry: the bag has no nav_msgs/Odometry topic and no /tf; it has: "
                              f"{_describe_topics(reader)}", path=label)
    if topics.image is None and topics.scan is None and topics.pointcloud is None and topics.depth is None:
        raise ImportDataError("nothing to make frames from: no image, scan, point cloud or depth topic; it has: "
                              f"{_describe_topics(reader)}", path=label)
    if topics.scan is not None and topics.pointcloud is not None:
        raise ImportDataError("give either --scan-topic or --pointcloud-topic, not both", path=label)
    if (topics.image is not None or topics.depth is not None) and topics.camera_info is None:
        raise ImportDataError("images need intrinsics: give --camera-info-topic (sensor_msgs/CameraInfo)", path=label)
    return topics, detected


def _first_pass(reader: Any, topics: BagTopics, options: BagImportOptions, label: Path) -> _FirstPass:
    """Everything but the pixels: stamps, scans, odometry, ground-truth poses, tf, camera info, image sizes."""
    out = _FirstPass()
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
    for connection, bag_ns, raw in reader.messages(connections=wanted):
        role = role_of[connection.topic]
        try:
            msg = reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise ImportDataError(f"cannot decode a {connection.msgtype} message on '{connection.topic}': {error}",
                                  path=label) from None
        offset = offsets.get(connection.topic, 0.0)
        try:
            if role in ("tf", "odom") and base_type(connection.msgtype) == "tf2_msgs/TFMessage":
                static = strip_frame(connection.topic) == "tf_static"
                for transform in msg.transforms:
                    t = stamp_ns(transform, bag_ns) * 1e-9 + offset
                    if not static:
                        out.tf_lag.append(bag_ns * 1e-9 - t)
                    out.tree.add(transform.header.frame_id, transform.child_frame_id, Transform.from_msg(transform.transform),
                                 None if static else t)
                continue
            if role in ("camera_info", "depth_info"):
                if connection.topic not in out.cameras:
                    out.cameras[connection.topic] = (camera_from_info(msg), getattr(msg.header, "frame_id", None))
                continue
            stream = out.streams.setdefault(role, _Stream(connection.topic))
            header_ns = stamp_ns(msg, 0)
            stream.stamped.append(header_ns > 0)
            stream.t.append((header_ns if header_ns > 0 else bag_ns) * 1e-9 + offset)
            stream.receive.append(bag_ns * 1e-9)
            if stream.frame_id is None and getattr(msg, "header", None) is not None:
                stream.frame_id = strip_frame(msg.header.frame_id) or None
            _read_item(role, msg, stream, out, options)
        except ValueError as error:
            raise ImportDataError(f"topic '{connection.topic}': {error}", path=label) from None
    return out


def _image_size(msg: Any) -> tuple[int, int]:
    if not hasattr(msg, "format"):
        return int(msg.width), int(msg.height)
    from PIL import Image

    _, data = decode_compressed_image(msg)
    with Image.open(io.BytesIO(data)) as image:
        return image.size


def _read_item(role: str, msg: Any, stream: _Stream, out: _FirstPass, options: BagImportOptions) -> None:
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
        if role == "odom" and out.odom_child is None and getattr(msg, "child_frame_id", ""):
            out.odom_child = strip_frame(msg.child_frame_id)


# ------------------------------------------------------------------ clocks, extrinsics

def _clock_notes(first: _FirstPass, options: BagImportOptions) -> list[str]:
    """Per-topic lag (receive - header) against the median of all topics; one warning per outlier."""
    lags: dict[str, float] = {}
    for stream in first.streams.values():
        stamped = np.asarray(stream.stamped, dtype=bool)
        if stamped.sum() >= 2:
            lags[stream.topic] = float(np.median(np.asarray(stream.receive)[stamped] - stream.times()[stamped]))
    if len(first.tf_lag) >= 2:
        lags["/tf"] = float(np.median(first.tf_lag))
    notes: list[str] = []
    if len(lags) < 2:
        return notes
    reference = float(np.median(list(lags.values())))
    for topic, lag in lags.items():
        skew = reference - lag
        if abs(skew) > options.clock_warning_s:
            note = (f"clock: '{topic}' header stamps are {abs(skew):.2f} s {'later' if skew > 0 else 'earlier'} than "
                    f"its receive times suggest (its lag {lag:+.3f} s, the topics' median {reference:+.3f} s); "
                    f"if its clock is off, correct it with --time-offset {topic}={-skew:+.2f}")
            notes.append(note)
    for topic, offset in options.time_offsets.items():
        notes.append(f"clock: '{topic}' stamps shifted by {offset:+.3f} s (--time-offset)")
    return notes


def _body_transform(tree: TfTree, base: str, frame: str | None) -> Transform | None:
    """The sensor frame in the base frame, with a camera optical frame turned to the body convention."""
    if frame is None or strip_frame(frame) == strip_frame(base):
        return Transform() if frame is not None else None
    transform = tree.rest_transform(base, frame)
    if transform is None:
        return None
    if "optical" in frame:
        transform = Transform(transform.translation, transform.rotation @ OPTICAL_IN_BODY.T)
    return transform


def _mount(transform: Transform, frame: str) -> SensorMount:
    roll, pitch, yaw = transform.roll_pitch_yaw()
    x, y, z = (float(v) for v in transform.translation)
    return SensorMount(x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw, frame=frame)


@dataclass
class _Mounts:
    base: str
    laser: SensorMount | None = None
    laser_flipped: bool = False
    camera: SensorMount | None = None
    depth_optical: Transform | None = None
    notes: list[str] = field(default_factory=list)


def _extrinsics(first: _FirstPass, topics: BagTopics) -> _Mounts:
    base = strip_frame(topics.base_frame or first.odom_child or "base_link")
    mounts = _Mounts(base=base)
    tree = first.tree
    scan_stream = first.streams.get("scan") or first.streams.get("pointcloud")
    if scan_stream is not None and scan_stream.frame_id:
        transform = _body_transform(tree, base, scan_stream.frame_id)
        if transform is None:
            mounts.notes.append(f"extrinsics: laser frame '{scan_stream.frame_id}' is not linked to '{base}' in tf; "
                                "scans are taken as mounted at the robot's origin")
        else:
            up = transform.rotation[:, 2]
            mounts.laser_flipped = bool(up[2] < -0.9)
            if abs(up[2]) < 0.9:
                mounts.notes.append(f"extrinsics: laser '{scan_stream.frame_id}' is tilted "
                                    f"{math.degrees(math.acos(min(1.0, abs(up[2])))):.0f} deg; its scan is used as planar")
            mounts.laser = _mount(transform, scan_stream.frame_id)
            mounts.notes.append(f"extrinsics: laser '{scan_stream.frame_id}' at x {mounts.laser.x:+.3f} y "
                                f"{mounts.laser.y:+.3f} m, yaw {math.degrees(mounts.laser.yaw):+.1f} deg in '{base}'"
                                + (" (upside down: scan mirrored)" if mounts.laser_flipped else ""))
    camera_stream = first.streams.get("image") or first.streams.get("depth")
    if camera_stream is not None and camera_stream.frame_id:
        transform = _body_transform(tree, base, camera_stream.frame_id)
        if transform is None:
            mounts.notes.append(f"extrinsics: camera frame '{camera_stream.frame_id}' is not linked to '{base}' in tf; "
                                "the camera is taken as looking forward from the robot's origin")
        else:
            mounts.camera = _mount(transform, camera_stream.frame_id)
            mounts.notes.append(f"extrinsics: camera '{camera_stream.frame_id}' at x {mounts.camera.x:+.3f} y "
                                f"{mounts.camera.y:+.3f} z {mounts.camera.z:+.3f} m, yaw "
                                f"{math.degrees(mounts.camera.yaw):+.1f} deg in '{base}'")
    depth_stream = first.streams.get("depth")
    if depth_stream is not None:
        body = _body_transform(tree, base, depth_stream.frame_id) if depth_stream.frame_id else None
        body = body or Transform()
        mounts.depth_optical = Transform(body.translation, body.rotation @ OPTICAL_IN_BODY)
    return mounts


def _flip(scan: dict[str, Any]) -> dict[str, Any]:
    """The scan of an upside-down laser as seen from above: angles negated, order reversed."""
    n = len(scan["ranges"])
    angle_max = scan["angle_min"] + (n - 1) * scan["angle_increment"]
    return {**scan, "angle_min": -angle_max, "ranges": list(reversed(scan["ranges"]))}


# ------------------------------------------------------------------ synchronization

@dataclass
class _Plan:
    """Which reference messages become frames, and what each frame takes from the other streams."""

    reference: str
    t: NDArray[np.float64]
    order: NDArray[np.int64]
    selected: list[int]
    odom: NDArray[np.float64]
    scan_pick: NDArray[np.int64] | None
    scan_motion: NDArray[np.float64] | None
    depth_pick: NDArray[np.int64] | None
    depth_motion: NDArray[np.float64] | None
    dropped: Counter
    tolerances: dict[str, float]
    rates_hz: dict[str, float]


def _tolerance(options: BagImportOptions, *streams: _Stream | None) -> float:
    if options.sync_tolerance_s is not None:
        return options.sync_tolerance_s
    periods = [p for p in (s.period() for s in streams if s is not None) if p is not None]
    return 0.5 * (max(periods) if periods else FALLBACK_PERIOD_S)


def _odometry_at(first: _FirstPass, topics: BagTopics, base: str, times: NDArray[np.float64], tol: float,
                 max_gap: float, label: Path) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    stream = first.streams.get("odom")
    if stream is not None:
        o = np.argsort(stream.times(), kind="stable")
        t = stream.times()[o]
        poses = np.asarray(stream.items, dtype=np.float64)[o]
        keep = np.concatenate([[True], np.diff(t) > 0])
        return interpolate_poses(t[keep], poses[keep], times, tol, max_gap)
    try:
        return first.tree.planar_poses(topics.odom_frame, base, times, tol, max_gap)
    except KeyError as error:
        raise ImportDataError(str(error.args[0]), path=label) from None


def _synchronize(first: _FirstPass, topics: BagTopics, options: BagImportOptions, base: str, label: Path,
                 depth_scan: bool) -> _Plan:
    streams = first.streams
    reference = "image" if "image" in streams else "scan" if ("scan" in streams or "pointcloud" in streams) else "depth"
    ref = streams.get(reference) or streams.get("pointcloud")
    if ref is None or not ref.t:
        raise ImportDataError(f"no {reference} messages to make frames from", path=label)
    scans = None if reference == "scan" or depth_scan else (streams.get("scan") or streams.get("pointcloud"))
    depth = streams.get("depth") if reference != "depth" else None
    odom_stream = streams.get("odom")
    rates = {name: 1.0 / p for name, s in streams.items() if name != "gt" and (p := s.period())}
    tolerances: dict[str, float] = {}
    odom_tol = _tolerance(options, ref, odom_stream)
    ref_t = ref.times()
    order = np.argsort(ref_t, kind="stable")
    t = ref_t[order]
    odom, odom_ok = _odometry_at(first, topics, base, t, odom_tol, options.max_gap_s, label)
    scan_pick = scan_motion = depth_pick = depth_motion = None
    scan_ok = depth_ok = motion_ok = depth_motion_ok = np.ones(len(t), dtype=bool)
    if scans is not None:
        tolerances["scan"] = tol = _tolerance(options, ref, scans)
        scan_t = scans.times()
        scan_order = np.argsort(scan_t, kind="stable")
        nearest = nearest_within(scan_t[scan_order], t, tol)
        scan_pick = np.where(nearest >= 0, scan_order[np.maximum(nearest, 0)], -1)
        scan_ok = scan_pick >= 0
        at_scan, motion_ok = _odometry_at(first, topics, base, np.where(scan_ok, scan_t[np.maximum(scan_pick, 0)], t),
                                          odom_tol, options.max_gap_s, label)
        scan_motion = se2_relative(np.nan_to_num(odom), np.nan_to_num(at_scan))
    if depth is not None:
        tolerances["depth"] = tol = _tolerance(options, ref, depth)
        depth_t = depth.times()
        depth_order = np.argsort(depth_t, kind="stable")
        nearest = nearest_within(depth_t[depth_order], t, tol)
        depth_pick = np.where(nearest >= 0, depth_order[np.maximum(nearest, 0)], -1)
        depth_ok = depth_pick >= 0
        if depth_scan:
            at_depth, depth_motion_ok = _odometry_at(first, topics, base,
                                                     np.where(depth_ok, depth_t[np.maximum(depth_pick, 0)], t),
                                                     odom_tol, options.max_gap_s, label)
            depth_motion = se2_relative(np.nan_to_num(odom), np.nan_to_num(at_depth))
    beams = Counter(len(s["ranges"]) for s in scans.items).most_common(1)[0][0] if scans is not None and scans.items else None
    ref_beams = Counter(len(s["ranges"]) for s in ref.items).most_common(1)[0][0] if ref.items else None
    dropped: Counter = Counter()
    selected: list[int] = []
    last_t = -math.inf
    for k in range(len(t)):
        reason = None
        if t[k] <= last_t:
            reason = "duplicate timestamp"
        elif not odom_ok[k]:
            reason = "no odometry at that time"
        elif not scan_ok[k]:
            reason = f"no scan within {tolerances['scan']:.3f} s"
        elif not depth_ok[k]:
            reason = f"no depth image within {tolerances['depth']:.3f} s"
        elif scans is not None and not motion_ok[k]:
            reason = "no odometry at the scan's time"
        elif not depth_motion_ok[k]:
            reason = "no odometry at the depth image's time"
        elif scans is not None and len(scans.items[scan_pick[k]]["ranges"]) != beams:
            reason = "scan with an unusual beam count"
        elif ref.items and ref_beams is not None and len(ref.items[order[k]]["ranges"]) != ref_beams:
            reason = "scan with an unusual beam count"
        if reason is not None:
            dropped[reason] += 1
            continue
        selected.append(k)
        last_t = t[k]
    if options.every > 1:
        kept = selected[:: options.every]
        if len(selected) > len(kept):
            dropped[f"left out by --every {options.every}"] += len(selected) - len(kept)
        selected = kept
    return _Plan(reference, t, order, selected, odom, scan_pick, scan_motion, depth_pick, depth_motion, dropped,
                 tolerances, rates)


# ------------------------------------------------------------------ second pass: pixels

def _write_pixels(reader: Any, topic: str, role: str, chosen: dict[int, str], folder: Path, label: Path,
                  on_depth: Any = None) -> dict[int, str]:
    """Decode and write the chosen messages (ordinal -> file stem) of one topic; returns ordinal -> path.

    ``on_depth(ordinal, depth_m)`` sees each chosen depth image (depth -> scan).
    """
    from PIL import Image

    written: dict[int, str] = {}
    if not chosen:
        return written
    folder.mkdir(parents=True, exist_ok=True)
    last = max(chosen)
    connections = [c for c in reader.connections if c.topic == topic]
    for ordinal, (connection, _, raw) in enumerate(reader.messages(connections=connections)):
        if ordinal > last:
            break
        stem = chosen.get(ordinal)
        if stem is None:
            continue
        msg = reader.deserialize(raw, connection.msgtype)
        try:
            if role == "image":
                if hasattr(msg, "format"):
                    ext, data = decode_compressed_image(msg)
                    (folder / f"{stem}.{ext}").write_bytes(data)
                else:
                    ext = "png"
                    Image.fromarray(decode_image(msg)).save(folder / f"{stem}.{ext}")
            else:
                ext = "png"
                depth = decode_depth(msg)
                if on_depth is not None:
                    on_depth(ordinal, depth)
                millimetres = np.where(np.isfinite(depth) & (depth < 65.535), np.rint(depth * 1000.0), 0.0)
                Image.fromarray(millimetres.astype(np.uint16)).save(folder / f"{stem}.{ext}")
        except (ValueError, OSError) as error:
            raise ImportDataError(f"topic '{connection.topic}': {error}", path=label) from None
        written[ordinal] = f"{folder.name}/{stem}.{ext}"
    return written


# ------------------------------------------------------------------ the dataset side

@dataclass
class _Target:
    """The dataset the sequence goes into: an existing one (appended to) or a new one."""

    root: Path
    existing: Dataset | None
    occupancy: OccupancyMap

    @property
    def has_mapping(self) -> bool:
        return self.existing is not None and bool(self.existing.mapping_names)


def _open_target(out: Path, map_yaml: str | Path | None, label: Path) -> _Target:
    existing = Dataset.open(out) if (out / DATASET_FILE).is_file() else None
    if existing is None:
        if map_yaml is None:
            raise ImportDataError(f"--map is required to create a new dataset in {out}", path=label)
        return _Target(out, None, load_map(map_yaml))
    occupancy = existing.map
    if map_yaml is not None:
        given = load_map(map_yaml)
        if given.content_hash != occupancy.content_hash:
            raise ImportDataError(f"--map {map_yaml} differs from the dataset's {existing.map_path}; a dataset has one "
                                  "map (leave --map out to use it, or import into a new --out)", path=label)
    return _Target(out, existing, occupancy)


def _same_camera(a: CameraModel, b: CameraModel) -> bool:
    pairs = [(a.width, b.width), (a.height, b.height), (a.fx, b.fx), (a.fy, b.fy), (a.cx, b.cx), (a.cy, b.cy)]
    return all(abs(float(x) - float(y)) <= MOUNT_TOLERANCE * max(1.0, abs(float(x))) for x, y in pairs)


def _same_mount(a: SensorMount | None, b: SensorMount | None) -> bool:
    if a is None or b is None:
        return a is b
    return all(abs(getattr(a, k) - getattr(b, k)) <= MOUNT_TOLERANCE for k in ("x", "y", "z", "yaw"))


def _describe_camera(c: CameraModel) -> str:
    return f"{c.width}x{c.height} fx {c.fx:.1f} fy {c.fy:.1f} cx {c.cx:.1f} cy {c.cy:.1f}"


def _dataset_info(target: _Target, sequence: str, kind: str, camera: CameraModel, extrinsics: Extrinsics | None,
                  options: BagImportOptions, source: dict[str, Any], label: Path) -> DatasetInfo:
    """The new ``dataset.yaml``: the existing one with this sequence added (checked for agreement), or a fresh one."""
    if target.existing is None:
        data: dict[str, Any] = {"name": options.name or sequence, "domain": options.domain or "lab",
                                "camera": camera.model_dump(mode="json"), "sequences": {"mapping": [], "test": []},
                                "map": "map.yaml", "format_version": 1}
        if extrinsics is not None:
            data["extrinsics"] = extrinsics.model_dump(mode="json", exclude_none=True)
    else:
        info = target.existing.info
        if options.domain is not None and options.domain != info.domain:
            raise ImportDataError(f"--domain {options.domain} differs from the dataset's domain {info.domain}", path=label)
        if not _same_camera(camera, info.camera):
            raise ImportDataError(f"this bag's camera ({_describe_camera(camera)}) differs from the dataset's "
                                  f"({_describe_camera(info.camera)}); a dataset has one camera: import it into "
                                  "another --out", path=label)
        if abs(camera.max_range_m - info.camera.max_range_m) > MOUNT_TOLERANCE:
            raise ImportDataError(f"--max-range {camera.max_range_m:g} differs from the dataset's camera.max_range_m "
                                  f"{info.camera.max_range_m:g}", path=label)
        old = info.extrinsics or Extrinsics()
        new = extrinsics or Extrinsics()
        for name in ("laser", "camera"):
            if getattr(old, name) is not None and getattr(new, name) is not None and \
                    not _same_mount(getattr(old, name), getattr(new, name)):
                raise ImportDataError(f"this bag's {name} mount {getattr(new, name).planar()} differs from the "
                                      f"dataset's {getattr(old, name).planar()} (extrinsics.{name}); import it into "
                                      "another --out", path=label)
        data = info.model_dump(mode="json")
        merged = Extrinsics(base_frame=old.base_frame or new.base_frame, laser=old.laser or new.laser,
                            camera=old.camera or new.camera)
        if merged.laser is not None or merged.camera is not None:
            data["extrinsics"] = merged.model_dump(mode="json", exclude_none=True)
        for listed in ("mapping", "test"):
            data["sequences"][listed] = [n for n in data["sequences"][listed] if n != sequence]
    data["sequences"][kind].append(sequence)
    sources = dict((data.get("source") or {}).get("sequences", {})) if target.existing is not None else {}
    sources[sequence] = source
    data["source"] = {"format": "rosbag", "sequences": sources}
    return DatasetInfo.model_validate(data)


def _choose_kind(options: BagImportOptions, target: _Target) -> tuple[str, str]:
    if options.kind is not None:
        if options.kind not in ("mapping", "test"):
            raise ImportDataError(f"--kind must be mapping or test, got '{options.kind}'")
        return options.kind, "as asked"
    if target.has_mapping:
        return "test", "test: the dataset already has a mapping sequence"
    return "mapping", "mapping: the dataset had no mapping sequence yet"


def _check_clash(target: _Target, sequence: str, replace: bool, label: Path) -> bool:
    """True when ``sequence`` exists and will be replaced; an error when it exists without ``replace``."""
    exists = target.existing is not None and sequence in target.existing.mapping_names + target.existing.test_names
    folder_exists = (target.root / "sequences" / sequence).exists()
    if (exists or folder_exists) and not replace:
        raise ImportDataError(f"the dataset already has a sequence '{sequence}'; choose another --sequence, or pass "
                              "--replace to overwrite it", path=label)
    return exists or folder_exists


# ------------------------------------------------------------------ ground truth

def _ground_truth(first: _FirstPass, topics: BagTopics, options: BagImportOptions, gt_tum: str | Path | None,
                  t: NDArray[np.float64], label: Path) -> tuple[NDArray[np.float64], NDArray[np.bool_], str] | None:
    sources = [s for s in (gt_tum is not None and "TUM", topics.gt is not None and "topic",
                           options.gt_frames is not None and "tf") if s]
    if len(sources) > 1:
        raise ImportDataError("give one ground-truth source: --gt, --gt-topic or --gt-frames", path=label)
    if not sources:
        return None
    ref_period = FALLBACK_PERIOD_S
    if gt_tum is not None:
        gt = read_tum(gt_tum)
        period = float(np.median(np.diff(gt.t))) if len(gt.t) > 1 else ref_period
        tol = options.sync_tolerance_s if options.sync_tolerance_s is not None else 0.5 * period
        poses, ok = interpolate_poses(gt.t, gt.poses, t, tol, options.max_gap_s)
        return poses, ok, "the TUM file"
    if topics.gt is not None:
        stream = first.streams.get("gt")
        if stream is None or not stream.t:
            raise ImportDataError(f"no ground-truth poses on '{topics.gt}'", path=label)
        o = np.argsort(stream.times(), kind="stable")
        gt_t = stream.times()[o]
        poses = np.asarray(stream.items, dtype=np.float64)[o]
        keep = np.concatenate([[True], np.diff(gt_t) > 0])
        tol = _tolerance(options, stream)
        poses, ok = interpolate_poses(gt_t[keep], poses[keep], t, tol, options.max_gap_s)
        return poses, ok, f"'{topics.gt}'"
    parent, child = options.gt_frames  # type: ignore[misc]
    tol = options.sync_tolerance_s if options.sync_tolerance_s is not None else 0.5 * ref_period
    try:
        poses, ok = first.tree.planar_poses(parent, child, t, tol, options.max_gap_s)
    except KeyError as error:
        raise ImportDataError(str(error.args[0]), path=label) from None
    return poses, ok, f"tf {parent} -> {child}"


# ------------------------------------------------------------------ the import

def _check_options(options: BagImportOptions, label: Path) -> None:
    if options.every < 1 or options.max_gap_s <= 0 or (options.sync_tolerance_s is not None
                                                       and options.sync_tolerance_s < 0):
        raise ImportDataError(f"need every >= 1, sync tolerance >= 0 and max gap > 0, got {options.every}, "
                              f"{options.sync_tolerance_s}, {options.max_gap_s}", path=label)
    if options.camera_max_range_m is not None and not options.camera_max_range_m > 0:
        raise ImportDataError(f"--max-range must be positive, got {options.camera_max_range_m}", path=label)
    if options.domain is not None and options.domain not in ("lab", "grocery"):
        raise ImportDataError(f"--domain must be lab or grocery, got '{options.domain}'", path=label)
    try:
        options.depth_slice.check()
    except ValueError as error:
        raise ImportDataError(str(error), path=label) from None


def _camera(first: _FirstPass, topics: BagTopics, options: BagImportOptions, target: _Target,
            label: Path) -> CameraModel:
    if options.camera_max_range_m is not None:
        max_range = options.camera_max_range_m
    elif target.existing is not None:
        max_range = target.existing.camera.max_range_m
    else:
        max_range = 10.0
    if topics.image is None and topics.depth is None or topics.camera_info is None:
        return CameraModel.model_validate({**NO_IMAGE_CAMERA, "max_range_m": max_range})
    if topics.camera_info not in first.cameras:
        raise ImportDataError(f"no camera info on '{topics.camera_info}'", path=label)
    camera = first.cameras[topics.camera_info][0].model_copy(update={"max_range_m": max_range})
    sizes = first.image_sizes if topics.image is not None else first.depth_sizes
    wrong = {size: n for size, n in sizes.items() if size != (camera.width, camera.height)}
    if wrong:
        (w, h), n = max(wrong.items(), key=lambda item: item[1])
        source = topics.image if topics.image is not None else topics.depth
        raise ImportDataError(f"{n} images on '{source}' are {w}x{h}, but camera info '{topics.camera_info}' says "
                              f"{camera.width}x{camera.height}: give the camera info of these images "
                              "(--camera-info-topic)", path=label)
    return camera


def import_bag(
    bags: SequenceType[str | Path],
    map_yaml: str | Path | None,
    out: str | Path,
    topics: BagTopics = BagTopics(),
    options: BagImportOptions = BagImportOptions(),
    gt_tum: str | Path | None = None,
) -> BagImportSummary:
    """Import one recording (a ROS2 bag, or one or more ROS1 bags) as a sequence of a dataset.

    Args:
        bags: ROS1 ``.bag`` files, or one ROS2 bag (folder with ``metadata.yaml``, ``.mcap`` or ``.db3``).
        map_yaml: the occupancy map (ROS map_server YAML); needed for a new dataset, checked against an
            existing one's.
        out: the dataset folder: created, or appended to when it holds a ``dataset.yaml``.
        topics: topic of each stream (unset roles are detected by message type).
        options: synchronization, depth/cloud slicing, naming and output choices.
        gt_tum: ground-truth poses in the map frame (TUM), interpolated at the frame times.
    """
    paths = [Path(b) for b in bags]
    if not paths:
        raise ImportDataError("no bag given")
    label = _bag_label(paths)
    _check_options(options, label)
    target = _open_target(Path(out), map_yaml, label)
    kind, kind_reason = _choose_kind(options, target)
    stem = paths[0].name.removesuffix(".bag").removesuffix(".mcap").removesuffix(".db3")
    sequence = options.sequence or stem.replace("/", "_") or "bag"
    replacing = _check_clash(target, sequence, options.replace, label)

    reader = _open_reader(paths, label)
    staging = target.root / "sequences" / f".{sequence}.importing"
    try:
        topics, detected = _resolve_topics(reader, topics, label)
        first = _first_pass(reader, topics, options, label)
        camera = _camera(first, topics, options, target, label)
        clock = _clock_notes(first, options)
        for note in clock:
            log.warning("%s: %s", label, note)
        mounts = _extrinsics(first, topics)
        depth_scan = topics.depth is not None and (options.scan_from_depth or (topics.scan is None
                                                                               and topics.pointcloud is None))
        plan = _synchronize(first, topics, options, mounts.base, label, depth_scan)
        gaps = _gap_notes(first, options.max_gap_s, label)
        if not plan.selected:
            why = ", ".join(f"{n} {r}" for r, n in plan.dropped.most_common()) or "no reference messages"
            raise ImportDataError(f"no frame could be synchronized ({why})", path=label)
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir(parents=True)
        frames = _frames(reader, first, topics, plan, mounts, camera, depth_scan, options, staging, label)
    except BaseException:
        reader.close()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    reader.close()
    try:
        gt = _ground_truth(first, topics, options, gt_tum, plan.t[plan.selected], label)
        if gt is not None:
            gt_poses, gt_ok, gt_source = gt
            if (~gt_ok).any():
                plan.dropped[f"frames without ground truth (outside {gt_source})"] += int((~gt_ok).sum())
            for i, frame in enumerate(frames):
                if gt_ok[i]:
                    frame["gt"] = [float(v) for v in gt_poses[i]]
        extrinsics = None
        if mounts.laser is not None or mounts.camera is not None:
            extrinsics = Extrinsics(base_frame=mounts.base, laser=mounts.laser, camera=mounts.camera)
        source = {"bags": [p.name for p in paths], "topics": topics.used(),
                  "sync_tolerance_s": plan.tolerances, "every": options.every,
                  "time_offsets": dict(options.time_offsets), "scan_from_depth": depth_scan}
        info = _dataset_info(target, sequence, kind, camera, extrinsics, options, source, label)
        write_frames(staging / "frames.jsonl", frames)
        if target.existing is None:
            save_map(target.occupancy, target.root / "map.yaml")
        final = target.root / "sequences" / sequence
        old = target.root / "sequences" / f".{sequence}.replaced"
        if old.exists():
            shutil.rmtree(old)
        if final.exists():
            final.replace(old)
        staging.replace(final)
        write_dataset_info(target.root, info)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    dataset = Dataset.open(target.root)
    if plan.dropped:
        log.warning("%s: dropped %s", label, ", ".join(f"{n} {r}" for r, n in plan.dropped.most_common()))
    t_sel = plan.t[plan.selected]
    action = "created" if target.existing is None else ("sequence replaced" if replacing else "appended to")
    return BagImportSummary(
        dataset=dataset, sequence=sequence, kind=kind, kind_reason=kind_reason, bags=paths, topics=topics.used(),
        detected=detected, reference=plan.reference, candidates=len(plan.t), written=len(frames),
        dropped=plan.dropped, gaps=gaps, camera=camera, duration_s=float(t_sel[-1] - t_sel[0]),
        tolerances=plan.tolerances, rates_hz=plan.rates_hz, clock=clock, extrinsics=mounts.notes, action=action)


def _gap_notes(first: _FirstPass, max_gap_s: float, label: Path) -> list[str]:
    notes = []
    names = {"image": "image", "depth": "depth", "scan": "scan", "pointcloud": "scan", "odom": "odometry"}
    for role, stream in first.streams.items():
        if role not in names:
            continue
        for start, gap in find_gaps(np.sort(stream.times()), max_gap_s):
            note = f"{names[role]} stream has a {gap:.2f} s gap after t = {start:.3f} s"
            notes.append(note)
            log.warning("%s: %s", label, note)
    return notes


def _with_mount(scan: dict[str, Any], mount: NDArray[np.float64] | tuple[float, float, float]) -> dict[str, Any]:
    values = [float(v) for v in mount]
    if max(abs(v) for v in values) < 1e-9:
        return scan
    return {**scan, "mount": values}


def _frames(reader: Any, first: _FirstPass, topics: BagTopics, plan: _Plan, mounts: _Mounts, camera: CameraModel,
            depth_scan: bool, options: BagImportOptions, folder: Path, label: Path) -> list[dict[str, Any]]:
    """The frame dicts of the plan, with the chosen images and depth images written into ``folder``."""
    laser = mounts.laser.planar() if mounts.laser is not None else (0.0, 0.0, 0.0)
    depth_stream = first.streams.get("depth")
    image_files: dict[int, str] = {}
    depth_files: dict[int, str] = {}
    depth_scans: dict[int, tuple[dict[str, Any], tuple[float, float, float]]] = {}
    if topics.image is not None:
        chosen = {int(plan.order[k]): f"{i:06d}" for i, k in enumerate(plan.selected)}
        image_files = _write_pixels(reader, topics.image, "image", chosen, folder / "images", label)
    if depth_stream is not None:
        ordinal_of = (lambda k: int(plan.order[k])) if plan.reference == "depth" else (lambda k: int(plan.depth_pick[k]))
        chosen = {ordinal_of(k): f"{i:06d}" for i, k in enumerate(plan.selected)}
        info = first.cameras[first.depth_info][0] if first.depth_info in first.cameras else camera
        optical = mounts.depth_optical or Transform(rotation=OPTICAL_IN_BODY)

        def on_depth(ordinal: int, depth: NDArray[np.float32]) -> None:
            if not depth_scan:
                return
            if depth.shape != (info.height, info.width):
                raise ValueError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, but its camera info says "
                                 f"{info.width}x{info.height}")
            depth_scans[ordinal] = depth_to_scan(depth, info.fx, info.fy, info.cx, info.cy, optical.rotation,
                                                 optical.translation, options.depth_slice)

        depth_files = _write_pixels(reader, topics.depth, "depth", chosen, folder / "depth", label, on_depth)
    scan_stream = first.streams.get("scan") or first.streams.get("pointcloud")
    frames: list[dict[str, Any]] = []
    for k in plan.selected:
        frame: dict[str, Any] = {"t": float(plan.t[k]), "odom": [float(v) for v in plan.odom[k]]}
        if depth_scan and depth_stream is not None:
            ordinal = int(plan.order[k]) if plan.reference == "depth" else int(plan.depth_pick[k])  # type: ignore[index]
            scan, camera_mount = depth_scans[ordinal]
            motion = np.zeros(3) if plan.reference == "depth" else plan.depth_motion[k]  # type: ignore[index]
            frame["scan"] = _with_mount(scan, se2_compose(motion, camera_mount))
        elif scan_stream is not None and scan_stream.items:
            if plan.reference == "scan":
                scan, motion = scan_stream.items[int(plan.order[k])], np.zeros(3)
            else:
                scan, motion = scan_stream.items[int(plan.scan_pick[k])], plan.scan_motion[k]  # type: ignore[index]
            scan = _flip(scan) if mounts.laser_flipped else scan
            frame["scan"] = _with_mount(scan, se2_compose(motion, laser))
        if topics.image is not None:
            frame["image"] = image_files[int(plan.order[k])]
        if depth_stream is not None:
            frame["depth"] = depth_files[int(plan.order[k]) if plan.reference == "depth" else int(plan.depth_pick[k])]  # type: ignore[index]
        frames.append(frame)
    return frames

