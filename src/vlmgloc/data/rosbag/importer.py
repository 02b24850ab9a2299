"""ROS1 and ROS2 bags -> the dataset contract, with the ``rosbags`` package (no ROS install).

What is read (``vlmgloc import-bag``):

* images: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8, 8UC1, 8UC3 as BGR) written as PNG, or
  ``sensor_msgs/CompressedImage`` (JPEG/PNG, recognized by their bytes) written unchanged;
* depth: ``sensor_msgs/Image`` 16UC1/mono16 (millimetres) or 32FC1 (metres), or a ``compressedDepth``
  PNG (16UC1), written as 16-bit PNG in millimetres (0 = no depth);
* odometry: ``nav_msgs/Odometry`` or ``tf2_msgs/TFMessage`` (``odom_frame -> base_frame``, composing
  the chain of transforms between them; ``/tf_static`` is read too when the bag has it);
* a 2D scan: ``sensor_msgs/LaserScan`` as is, or a horizontal slice of a ``sensor_msgs/PointCloud2``
  (points with ``|z| < z_band_m`` binned by bearing, the nearest point per bin), both in their own
  sensor frame (assumed to sit on the robot's base: no extrinsics are applied);
* intrinsics: ``sensor_msgs/CameraInfo`` (fx, fy, cx, cy, size; hfov derived from fx).

Frames follow a reference stream (the images, or the scans without images); each frame takes the
nearest depth image and scan within ``sync_tolerance_s`` of its header stamp (bag receive time when
the header stamp is zero) and odometry interpolated at that time. A frame lacking a requested stream
is dropped and counted. Gaps in a stream longer than ``max_gap_s`` are warned about, and no odometry
is interpolated across one. Ground truth comes from a TUM file, interpolated the same way.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.contract import CameraModel
from vlmgloc.data.dataset import Dataset, DatasetWriter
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
    transform_pose,
)
from vlmgloc.data.rosbag.sync import find_gaps, interpolate_poses, nearest_within
from vlmgloc.data.tum import read_tum
from vlmgloc.errors import ImportDataError, MissingDependencyError, VlmGlocError
from vlmgloc.geometry import se2_compose
from vlmgloc.maps import load_map

__all__ = ["BagTopics", "BagImportOptions", "BagImportSummary", "import_bag"]

log = logging.getLogger(__name__)

NO_IMAGE_CAMERA: dict[str, Any] = {"hfov_deg": 60.0, "width": 640, "height": 480, "max_range_m": 10.0}
"""The contract needs a camera block; a laser-only bag gets this nominal one."""


@dataclass(frozen=True)
class BagTopics:
    """Which topics hold what (``None``: not used)."""

    image: str | None = None
    depth: str | None = None
    camera_info: str | None = None
    odom: str | None = None
    scan: str | None = None
    pointcloud: str | None = None
    odom_frame: str = "odom"
    base_frame: str = "base_link"


@dataclass(frozen=True)
class BagImportOptions:
    """How frames are selected and written."""

    every: int = 1
    sync_tolerance_s: float = 0.05
    max_gap_s: float = 1.0
    cloud: CloudSlice = CloudSlice()
    camera_max_range_m: float = 10.0
    sequence: str | None = None
    kind: str = "test"
    name: str | None = None


_ACCEPTED = {
    "image": ("sensor_msgs/Image", "sensor_msgs/CompressedImage"),
    "depth": ("sensor_msgs/Image", "sensor_msgs/CompressedImage"),
    "camera_info": ("sensor_msgs/CameraInfo",),
    "odom": ("nav_msgs/Odometry", "tf2_msgs/TFMessage"),
    "scan": ("sensor_msgs/LaserScan",),
    "pointcloud": ("sensor_msgs/PointCloud2",),
}


@dataclass
class _Streams:
    image_t: list[float] = field(default_factory=list)
    depth_t: list[float] = field(default_factory=list)
    scan_t: list[float] = field(default_factory=list)
    scans: list[dict[str, Any]] = field(default_factory=list)
    odom_t: list[float] = field(default_factory=list)
    odom: list[tuple[float, float, float]] = field(default_factory=list)
    tf: dict[tuple[str, str], list[tuple[float, tuple[float, float, float]]]] = field(default_factory=dict)
    tf_static: dict[tuple[str, str], tuple[float, float, float]] = field(default_factory=dict)
    camera: CameraModel | None = None
    camera_messages: int = 0


@dataclass
class BagImportSummary:
    """What :func:`import_bag` read and wrote."""

    dataset: Dataset
    sequence: str
    bags: list[Path]
    topics: dict[str, str]
    reference: str
    candidates: int
    written: int
    dropped: Counter
    gaps: list[str]
    camera: CameraModel
    duration_s: float

    def lines(self) -> list[str]:
        used = ", ".join(f"{k} {v}" for k, v in self.topics.items())
        out = [f"{', '.join(b.name for b in self.bags)}: {used}",
               f"{self.written} of {self.candidates} {self.reference} frames written to sequence "
               f"'{self.sequence}' ({self.duration_s:.1f} s)"]
        if self.dropped:
            out.append("dropped: " + ", ".join(f"{n} {why}" for why, n in self.dropped.most_common()))
        out.extend(self.gaps)
        c = self.camera
        out.append(f"camera: {c.width}x{c.height}, fx {c.fx:.1f}, fy {c.fy:.1f}, cx {c.cx:.1f}, cy {c.cy:.1f}, "
                   f"hfov {c.hfov_deg:.1f} deg")
        return out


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


def _chain(tf_parents: dict[str, str], source: str, target: str, where: Path) -> list[tuple[str, str]]:
    """Edges ``(parent, child)`` from ``source`` down to ``target`` in the tf tree."""
    path: list[tuple[str, str]] = []
    frame = target
    seen = {frame}
    while frame != source:
        parent = tf_parents.get(frame)
        if parent is None or parent in seen:
            known = ", ".join(sorted(set(tf_parents) | set(tf_parents.values()))) or "none"
            raise ImportDataError(f"tf has no chain from '{source}' to '{target}' (frames in the bag: {known})", path=where)
        path.append((parent, frame))
        seen.add(parent)
        frame = parent
    return path[::-1]


def _strip(frame: str) -> str:
    return frame.lstrip("/")


class _BagReader:
    """One pass over the chosen connections of a bag (or of several ROS1 bags read as one)."""

    def __init__(self, paths: SequenceType[Path], topics: BagTopics, options: BagImportOptions):
        self.paths = list(paths)
        self.label = _bag_label(self.paths)
        self.topics = topics
        self.options = options

    def open(self) -> Any:
        AnyReader, Stores, get_typestore = _rosbags()
        for path in self.paths:
            if not path.exists():
                raise ImportDataError("bag not found", path=path)
        is2 = any(p.suffix != ".bag" for p in self.paths)
        if is2 and len(self.paths) > 1:
            raise ImportDataError("several bags can only be read together when they are ROS1 .bag files",
                                  path=self.label)
        store = get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)
        try:
            reader = AnyReader(self.paths, default_typestore=store)
            reader.open()
        except VlmGlocError:
            raise
        except Exception as error:  # rosbags raises its own errors, OSError, or ValueError for bad files
            raise ImportDataError(f"cannot open bag: {error}", path=self.label) from None
        return reader

    def connections(self, reader: Any) -> dict[str, list[Any]]:
        """The connections of each requested role, checked against what the bag has."""
        if reader.message_count == 0:
            raise ImportDataError("bag is empty (no messages)", path=self.label)
        by_topic: dict[str, list[Any]] = {}
        for connection in reader.connections:
            by_topic.setdefault(connection.topic, []).append(connection)
        roles: dict[str, list[Any]] = {}
        for role in ("image", "depth", "camera_info", "odom", "scan", "pointcloud"):
            topic = getattr(self.topics, role)
            if topic is None:
                continue
            if topic not in by_topic:
                raise ImportDataError(f"topic '{topic}' (--{role.replace('_', '-')}-topic) is not in the bag; "
                                      f"it has: {_describe_topics(reader)}", path=self.label)
            kinds = {base_type(c.msgtype) for c in by_topic[topic]}
            if not kinds <= set(_ACCEPTED[role]):
                raise ImportDataError(f"topic '{topic}' has type {', '.join(sorted(kinds))}, but {role} needs "
                                      f"{' or '.join(_ACCEPTED[role])}", path=self.label)
            if sum(c.msgcount for c in by_topic[topic]) == 0:
                raise ImportDataError(f"topic '{topic}' has no messages", path=self.label)
            roles[role] = by_topic[topic]
        if "odom" in roles and base_type(roles["odom"][0].msgtype) == "tf2_msgs/TFMessage":
            static = [c for c in by_topic.get("/tf_static", []) if c not in roles["odom"]]
            if static:
                roles["tf_static"] = static
        return roles

    def read(self, reader: Any, roles: dict[str, list[Any]]) -> _Streams:
        """Everything but the pixels: stamps of images and depth, scans, odometry, tf, camera info."""
        streams = _Streams()
        role_of = {id(c): role for role, conns in roles.items() for c in conns}
        wanted = [c for conns in roles.values() for c in conns]
        for connection, bag_ns, raw in reader.messages(connections=wanted):
            role = role_of[id(connection)]
            try:
                msg = reader.deserialize(raw, connection.msgtype)
            except Exception as error:
                raise ImportDataError(f"cannot decode a {connection.msgtype} message on '{connection.topic}': {error}",
                                      path=self.label) from None
            t = stamp_ns(msg, bag_ns) * 1e-9
            try:
                if role == "image":
                    check_image(msg)
                    streams.image_t.append(t)
                elif role == "depth":
                    check_depth(msg)
                    streams.depth_t.append(t)
                elif role == "scan":
                    streams.scan_t.append(t)
                    streams.scans.append(laserscan_to_scan(msg))
                elif role == "pointcloud":
                    streams.scan_t.append(t)
                    streams.scans.append(pointcloud_to_scan(msg, self.options.cloud))
                elif role == "camera_info":
                    camera = camera_from_info(msg, self.options.camera_max_range_m)
                    streams.camera_messages += 1
                    if streams.camera is None:
                        streams.camera = camera
                elif role == "odom" and base_type(connection.msgtype) == "nav_msgs/Odometry":
                    streams.odom_t.append(t)
                    streams.odom.append(odometry_pose(msg))
                else:
                    for transform in msg.transforms:
                        key = (_strip(transform.header.frame_id), _strip(transform.child_frame_id))
                        pose = transform_pose(transform)
                        if role == "tf_static":
                            streams.tf_static[key] = pose
                        else:
                            streams.tf.setdefault(key, []).append((stamp_ns(transform, bag_ns) * 1e-9, pose))
            except ValueError as error:
                raise ImportDataError(f"topic '{connection.topic}': {error}", path=self.label) from None
        return streams


def _tf_odometry(streams: _Streams, topics: BagTopics, t_query: NDArray[np.float64], tolerance: float,
                 max_gap: float, where: Path) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    parents: dict[str, str] = {child: parent for parent, child in list(streams.tf) + list(streams.tf_static)}
    chain = _chain(parents, _strip(topics.odom_frame), _strip(topics.base_frame), where)
    poses = np.zeros((len(t_query), 3))
    valid = np.ones(len(t_query), dtype=bool)
    for edge in chain:
        if edge in streams.tf:
            samples = sorted(streams.tf[edge], key=lambda s: s[0])
            t_edge = np.array([s[0] for s in samples])
            p_edge = np.array([s[1] for s in samples])
            keep = np.concatenate([[True], np.diff(t_edge) > 0])
            edge_poses, edge_valid = interpolate_poses(t_edge[keep], p_edge[keep], t_query, tolerance, max_gap)
        else:
            edge_poses = np.broadcast_to(np.asarray(streams.tf_static[edge]), (len(t_query), 3))
            edge_valid = np.ones(len(t_query), dtype=bool)
        valid &= edge_valid
        poses = se2_compose(poses, np.where(edge_valid[:, None], edge_poses, 0.0))
    poses[~valid] = np.nan
    return poses, valid


def _write_pixels(reader: Any, roles: dict[str, list[Any]], role: str, chosen: dict[int, str], folder: Path,
                  label: Path) -> dict[int, str]:
    """Decode and write the chosen messages (ordinal -> file stem) of ``role``; returns ordinal -> path."""
    from PIL import Image

    written: dict[int, str] = {}
    if not chosen:
        return written
    folder.mkdir(parents=True, exist_ok=True)
    last = max(chosen)
    for ordinal, (connection, _, raw) in enumerate(reader.messages(connections=roles[role])):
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
                millimetres = np.where(np.isfinite(depth) & (depth < 65.535), np.rint(depth * 1000.0), 0.0)
                Image.fromarray(millimetres.astype(np.uint16)).save(folder / f"{stem}.{ext}")
        except (ValueError, OSError) as error:
            raise ImportDataError(f"topic '{connection.topic}': {error}", path=label) from None
        written[ordinal] = f"{folder.name}/{stem}.{ext}"
    return written


def import_bag(
    bags: SequenceType[str | Path],
    map_yaml: str | Path,
    out: str | Path,
    topics: BagTopics,
    options: BagImportOptions = BagImportOptions(),
    gt_tum: str | Path | None = None,
) -> BagImportSummary:
    """Import one recording (a ROS2 bag, or one or more ROS1 bags) as a sequence of a new dataset.

    Args:
        bags: ROS1 ``.bag`` files, or one ROS2 bag (folder with ``metadata.yaml``, ``.mcap`` or ``.db3``).
        map_yaml: the occupancy map (ROS map_server YAML) the dataset is localized in.
        out: the dataset folder to write.
        topics: topic of each stream; ``odom`` is required, and ``image`` or ``scan``/``pointcloud``.
        options: synchronization and output choices.
        gt_tum: ground-truth poses in the map frame (TUM), interpolated at the frame times.
    """
    paths = [Path(b) for b in bags]
    if not paths:
        raise ImportDataError("no bag given")
    label = _bag_label(paths)
    if topics.odom is None:
        raise ImportDataError("--odom-topic is required (nav_msgs/Odometry or tf)", path=label)
    if topics.image is None and topics.scan is None and topics.pointcloud is None:
        raise ImportDataError("need an --image-topic or a --scan-topic/--pointcloud-topic to make frames", path=label)
    if topics.scan is not None and topics.pointcloud is not None:
        raise ImportDataError("give either --scan-topic or --pointcloud-topic, not both", path=label)
    if topics.image is not None and topics.camera_info is None:
        raise ImportDataError("images need intrinsics: give --camera-info-topic (sensor_msgs/CameraInfo)", path=label)
    if options.every < 1 or options.sync_tolerance_s < 0 or options.max_gap_s <= 0:
        raise ImportDataError(f"need every >= 1, sync tolerance >= 0 and max gap > 0, got {options.every}, "
                              f"{options.sync_tolerance_s}, {options.max_gap_s}", path=label)
    occupancy = load_map(map_yaml)
    gt = read_tum(gt_tum) if gt_tum is not None else None

    bag = _BagReader(paths, topics, options)
    reader = bag.open()
    try:
        roles = bag.connections(reader)
        streams = bag.read(reader, roles)
        if topics.camera_info is not None and streams.camera is None:
            raise ImportDataError(f"no camera info on '{topics.camera_info}'", path=label)
        tol, max_gap = options.sync_tolerance_s, options.max_gap_s
        reference = "image" if topics.image is not None else "scan"
        ref_t = np.asarray(streams.image_t if reference == "image" else streams.scan_t, dtype=np.float64)
        order = np.argsort(ref_t, kind="stable")
        dropped: Counter = Counter()
        gap_notes: list[str] = []
        for stream, times in (("image", streams.image_t), ("depth", streams.depth_t), ("scan", streams.scan_t),
                              ("odometry", streams.odom_t)):
            for start, gap in find_gaps(np.sort(np.asarray(times, dtype=np.float64)), max_gap):
                note = f"{stream} stream has a {gap:.2f} s gap after t = {start:.3f} s"
                gap_notes.append(note)
                log.warning("%s: %s", label, note)

        t_sorted = ref_t[order]
        if streams.odom_t:
            o = np.argsort(np.asarray(streams.odom_t), kind="stable")
            odom_t = np.asarray(streams.odom_t)[o]
            odom_p = np.asarray(streams.odom)[o]
            keep = np.concatenate([[True], np.diff(odom_t) > 0])
            odom, odom_ok = interpolate_poses(odom_t[keep], odom_p[keep], t_sorted, tol, max_gap)
        else:
            odom, odom_ok = _tf_odometry(streams, topics, t_sorted, tol, max_gap, label)
        scan_t = np.asarray(streams.scan_t, dtype=np.float64)
        scan_order = np.argsort(scan_t, kind="stable")
        scan_idx = nearest_within(scan_t[scan_order], t_sorted, tol) if reference == "image" else np.arange(len(t_sorted))
        depth_t = np.asarray(streams.depth_t, dtype=np.float64)
        depth_order = np.argsort(depth_t, kind="stable")
        depth_idx = nearest_within(depth_t[depth_order], t_sorted, tol)
        n_ranges = Counter(len(s["ranges"]) for s in streams.scans).most_common(1)[0][0] if streams.scans else None

        selected: list[int] = []
        last_t = -math.inf
        for k, t in enumerate(t_sorted):
            if t <= last_t:
                dropped["duplicate timestamp"] += 1
                continue
            if not odom_ok[k]:
                dropped["no odometry at that time"] += 1
                continue
            if (topics.scan or topics.pointcloud) and reference == "image" and scan_idx[k] < 0:
                dropped[f"no scan within {tol} s"] += 1
                continue
            if topics.depth is not None and depth_idx[k] < 0:
                dropped[f"no depth within {tol} s"] += 1
                continue
            if streams.scans:
                scan = streams.scans[scan_order[scan_idx[k]]] if reference == "image" else streams.scans[order[k]]
                if len(scan["ranges"]) != n_ranges:
                    dropped["scan with an unusual beam count"] += 1
                    continue
            selected.append(k)
            last_t = t
        selected = selected[:: options.every]
        if not selected:
            why = ", ".join(f"{n} {r}" for r, n in dropped.most_common()) or "no reference messages"
            raise ImportDataError(f"no frame could be synchronized ({why})", path=label)

        stem = paths[0].name.removesuffix(".bag").removesuffix(".mcap").removesuffix(".db3")
        sequence = options.sequence or stem.replace("/", "_") or "bag"
        camera = streams.camera or CameraModel.model_validate(NO_IMAGE_CAMERA)
        writer = DatasetWriter(out, options.name or sequence, "lab", camera, occupancy,
                               extra={"source": {"format": "rosbag", "bags": [p.name for p in paths],
                                                 "topics": {k: v for k, v in vars(topics).items() if v is not None},
                                                 "sync_tolerance_s": tol, "every": options.every}})
        folder = writer.root / "sequences" / sequence
        image_files: dict[int, str] = {}
        depth_files: dict[int, str] = {}
        if topics.image is not None:
            chosen = {int(order[k]): f"{i:06d}" for i, k in enumerate(selected)}
            image_files = _write_pixels(reader, roles, "image", chosen, folder / "images", label)
        if topics.depth is not None:
            chosen = {int(depth_order[depth_idx[k]]): f"{i:06d}" for i, k in enumerate(selected)}
            depth_files = _write_pixels(reader, roles, "depth", chosen, folder / "depth", label)
    finally:
        reader.close()

    if gt is not None:
        gt_poses, gt_ok = interpolate_poses(gt.t, gt.poses, t_sorted[selected], tol, max_gap)
        if (~gt_ok).any():
            dropped["frames without ground truth (outside the TUM file)"] += int((~gt_ok).sum())
    frames = []
    for i, k in enumerate(selected):
        frame: dict[str, Any] = {"t": float(t_sorted[k]), "odom": [float(v) for v in odom[k]]}
        if gt is not None and gt_ok[i]:
            frame["gt"] = [float(v) for v in gt_poses[i]]
        if streams.scans:
            frame["scan"] = streams.scans[scan_order[scan_idx[k]]] if reference == "image" else streams.scans[order[k]]
        if topics.image is not None:
            frame["image"] = image_files[int(order[k])]
        if topics.depth is not None:
            frame["depth"] = depth_files[int(depth_order[depth_idx[k]])]
        frames.append(frame)
    writer.write_sequence(sequence, frames, kind=options.kind)
    dataset = writer.close()
    if dropped:
        log.warning("%s: dropped %s", label, ", ".join(f"{n} {r}" for r, n in dropped.most_common()))
    used = {role: getattr(topics, role) for role in ("image", "depth", "camera_info", "odom", "scan", "pointcloud")
            if getattr(topics, role) is not None}
    return BagImportSummary(dataset=dataset, sequence=sequence, bags=paths, topics=used, reference=reference,
                            candidates=len(t_sorted), written=len(frames), dropped=dropped, gaps=gap_notes,
                            camera=camera, duration_s=float(t_sorted[selected[-1]] - t_sorted[selected[0]]))
