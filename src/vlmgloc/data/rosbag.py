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

import io
import logging
import math
from collections import Counter
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.data.contract import CameraModel
from vlmgloc.data.dataset import Dataset, DatasetWriter
from vlmgloc.data.tum import read_tum
from vlmgloc.errors import ImportDataError, MissingDependencyError, VlmGlocError
from vlmgloc.geometry import angle_diff, quaternion_to_yaw, se2_compose, wrap_angle
from vlmgloc.maps import load_map

__all__ = [
    "BagTopics",
    "CloudSlice",
    "BagImportOptions",
    "BagImportSummary",
    "decode_image",
    "decode_compressed_image",
    "decode_depth",
    "camera_from_info",
    "laserscan_to_scan",
    "pointcloud_to_scan",
    "interpolate_poses",
    "nearest_within",
    "import_bag",
]

log = logging.getLogger(__name__)

NO_IMAGE_CAMERA: dict[str, Any] = {"hfov_deg": 60.0, "width": 640, "height": 480, "max_range_m": 10.0}
"""The contract needs a camera block; a laser-only bag gets this nominal one."""

IMAGE_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def _base_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` and ``sensor_msgs/Image`` -> ``sensor_msgs/Image``."""
    return msgtype.replace("/msg/", "/")


def _stamp_ns(msg: Any, bag_ns: int) -> int:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return bag_ns
    ns = int(stamp.sec) * 1_000_000_000 + int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))
    return ns if ns > 0 else bag_ns


# ------------------------------------------------------------------ pure decoders

def _pixels(msg: Any, dtype: np.dtype, channels: int) -> NDArray[Any]:
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize * channels
    data = np.asarray(msg.data, dtype=np.uint8)
    if height <= 0 or width <= 0:
        raise ValueError(f"empty image {width}x{height}")
    if step < width * item or data.size < step * height:
        raise ValueError(f"{data.size} bytes do not hold {height} rows of step {step} for {width} pixels of {item} bytes")
    rows = data[: step * height].reshape(height, step)[:, : width * item]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    out = np.ascontiguousarray(rows).view(dt).reshape(height, width, channels)
    return out.astype(np.dtype(dtype).newbyteorder("="))


def decode_image(msg: Any) -> NDArray[np.uint8]:
    """A ``sensor_msgs/Image`` colour or grey image as (H, W, 3) RGB or (H, W) grey uint8."""
    encoding = str(msg.encoding)
    if encoding in ("rgb8", "bgr8", "8UC3"):
        pixels = _pixels(msg, np.uint8, 3)
        return pixels if encoding == "rgb8" else pixels[..., ::-1].copy()
    if encoding in ("rgba8", "bgra8"):
        pixels = _pixels(msg, np.uint8, 4)[..., :3]
        return pixels.copy() if encoding == "rgba8" else pixels[..., ::-1].copy()
    if encoding in ("mono8", "8UC1"):
        return _pixels(msg, np.uint8, 1)[..., 0]
    raise ValueError(f"unsupported image encoding '{encoding}' (supported: {', '.join(IMAGE_ENCODINGS)})")


def decode_compressed_image(msg: Any) -> tuple[str, bytes]:
    """``(extension, bytes)`` of a ``sensor_msgs/CompressedImage`` (JPEG or PNG, checked by its magic)."""
    data = bytes(np.asarray(msg.data, dtype=np.uint8))
    if data[:3] == b"\xff\xd8\xff":
        return "jpg", data
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png", data
    raise ValueError(f"compressed image format '{msg.format}' is neither JPEG nor PNG")


def decode_depth(msg: Any) -> NDArray[np.float32]:
    """Depth in metres (NaN = no depth) from an Image (16UC1/mono16 mm, 32FC1 m) or compressedDepth PNG."""
    if hasattr(msg, "format"):
        fmt = str(msg.format)
        if "compressedDepth" not in fmt or "16UC1" not in fmt:
            raise ValueError(f"unsupported compressed depth format '{fmt}' (supported: '16UC1; compressedDepth png')")
        from PIL import Image

        raw = bytes(np.asarray(msg.data, dtype=np.uint8))
        start = raw.find(b"\x89PNG")
        if start < 0:
            raise ValueError("compressedDepth message holds no PNG")
        with Image.open(io.BytesIO(raw[start:])) as image:
            millimetres = np.asarray(image).astype(np.float32)
        depth = millimetres / 1000.0
    else:
        encoding = str(msg.encoding)
        if encoding in ("16UC1", "mono16"):
            depth = _pixels(msg, np.uint16, 1)[..., 0].astype(np.float32) / 1000.0
        elif encoding == "32FC1":
            depth = _pixels(msg, np.float32, 1)[..., 0].astype(np.float32)
        else:
            raise ValueError(f"unsupported depth encoding '{encoding}' (supported: {', '.join(DEPTH_ENCODINGS)})")
    depth[~np.isfinite(depth) | (depth <= 0.0)] = np.nan
    return depth


def camera_from_info(msg: Any, max_range_m: float = 10.0) -> CameraModel:
    """The dataset camera block from a ``sensor_msgs/CameraInfo`` (ROS1 ``K`` or ROS2 ``k``)."""
    k = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64).reshape(-1)
    width, height = int(msg.width), int(msg.height)
    if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"camera info has no usable intrinsics K={k.tolist()}")
    if width <= 0 or height <= 0:
        raise ValueError(f"camera info has image size {width}x{height}")
    fx, fy, cx, cy = float(k[0]), float(k[4]), float(k[2]), float(k[5])
    hfov = math.degrees(2.0 * math.atan(0.5 * width / fx))
    return CameraModel(hfov_deg=hfov, width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy, max_range_m=max_range_m)


def laserscan_to_scan(msg: Any) -> dict[str, Any]:
    """A ``sensor_msgs/LaserScan`` as a contract scan.

    inf/NaN, values below ``range_min`` and values at or above ``range_max`` (what many drivers send
    for no return) become ``None``.
    """
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    range_min, range_max = max(float(msg.range_min), 0.0), float(msg.range_max)
    if not (math.isfinite(range_max) and range_max > range_min):
        raise ValueError(f"laser scan has range_min {msg.range_min} and range_max {msg.range_max}")
    if not (math.isfinite(msg.angle_increment) and msg.angle_increment != 0.0):
        raise ValueError(f"laser scan has angle_increment {msg.angle_increment}")
    valid = np.isfinite(ranges) & (ranges >= range_min) & (ranges < range_max)
    return {
        "angle_min": float(msg.angle_min),
        "angle_increment": float(msg.angle_increment),
        "range_min": range_min,
        "range_max": range_max,
        "ranges": [float(r) if v else None for r, v in zip(ranges, valid)],
    }


@dataclass(frozen=True)
class CloudSlice:
    """How a 3D point cloud becomes a 2D scan.

    Attributes:
        z_band_m: points with ``|z - z_center_m| < z_band_m`` (sensor frame) are kept.
        z_center_m: height of the slice in the sensor frame.
        beams: angular bins over ``[-pi, pi)``.
        range_min_m, range_max_m: points nearer/farther (in the plane) are ignored.
    """

    z_band_m: float = 0.1
    z_center_m: float = 0.0
    beams: int = 360
    range_min_m: float = 0.3
    range_max_m: float = 100.0


_POINTFIELD_TYPES = {1: np.int8, 2: np.uint8, 3: np.int16, 4: np.uint16, 5: np.int32, 6: np.uint32,
                     7: np.float32, 8: np.float64}


def pointcloud_to_scan(msg: Any, config: CloudSlice = CloudSlice()) -> dict[str, Any]:
    """A horizontal slice of a ``sensor_msgs/PointCloud2`` as a contract scan: nearest point per bearing bin."""
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in ("x", "y", "z") if name not in fields]
    if missing:
        raise ValueError(f"point cloud has no {', '.join(missing)} field (has: {', '.join(fields) or 'none'})")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z"):
        f = fields[name]
        if int(f.datatype) not in _POINTFIELD_TYPES:
            raise ValueError(f"point field '{name}' has unknown datatype {f.datatype}")
        names.append(name)
        formats.append(np.dtype(_POINTFIELD_TYPES[int(f.datatype)]).newbyteorder(order))
        offsets.append(int(f.offset))
    point_step = int(msg.point_step)
    n_points = int(msg.width) * int(msg.height)
    data = np.asarray(msg.data, dtype=np.uint8)
    row_step = int(msg.row_step)
    if int(msg.height) > 1 and row_step != int(msg.width) * point_step:
        rows = data[: row_step * int(msg.height)].reshape(int(msg.height), row_step)[:, : int(msg.width) * point_step]
        data = np.ascontiguousarray(rows).reshape(-1)
    if data.size < n_points * point_step:
        raise ValueError(f"point cloud data has {data.size} bytes for {n_points} points of {point_step} bytes")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    points = np.frombuffer(data[: n_points * point_step].tobytes(), dtype=dtype)
    x, y, z = (points[n].astype(np.float64) for n in ("x", "y", "z"))
    planar = np.hypot(x, y)
    keep = (np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (np.abs(z - config.z_center_m) < config.z_band_m)
            & (planar >= config.range_min_m) & (planar < config.range_max_m))
    step = 2.0 * math.pi / config.beams
    bins = np.floor((np.arctan2(y[keep], x[keep]) + math.pi) / step).astype(np.int64) % config.beams
    nearest = np.full(config.beams, np.inf)
    np.minimum.at(nearest, bins, planar[keep])
    return {
        "angle_min": -math.pi + 0.5 * step,
        "angle_increment": step,
        "range_min": config.range_min_m,
        "range_max": config.range_max_m,
        "ranges": [float(r) if math.isfinite(r) else None for r in nearest],
    }


def _check_image(msg: Any) -> None:
    """Fail early (before anything is written) on an image this importer cannot decode."""
    if hasattr(msg, "format"):
        decode_compressed_image(msg)
    elif str(msg.encoding) not in IMAGE_ENCODINGS:
        raise ValueError(f"unsupported image encoding '{msg.encoding}' (supported: {', '.join(IMAGE_ENCODINGS)})")


def _check_depth(msg: Any) -> None:
    if hasattr(msg, "format"):
        fmt = str(msg.format)
        if "compressedDepth" not in fmt or "16UC1" not in fmt:
            raise ValueError(f"unsupported compressed depth format '{fmt}' (supported: '16UC1; compressedDepth png')")
    elif str(msg.encoding) not in DEPTH_ENCODINGS:
        raise ValueError(f"unsupported depth encoding '{msg.encoding}' (supported: {', '.join(DEPTH_ENCODINGS)})")


def _odometry_pose(msg: Any) -> tuple[float, float, float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return float(p.x), float(p.y), float(quaternion_to_yaw([q.x, q.y, q.z, q.w]))


def _transform_pose(msg: Any) -> tuple[float, float, float]:
    t, q = msg.transform.translation, msg.transform.rotation
    return float(t.x), float(t.y), float(quaternion_to_yaw([q.x, q.y, q.z, q.w]))


# ------------------------------------------------------------------ time alignment

def interpolate_poses(
    t_source: ArrayLike, poses: ArrayLike, t_query: ArrayLike, tolerance_s: float, max_gap_s: float = math.inf
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """SE(2) poses at ``t_query`` by linear interpolation (shortest way round for the angle).

    A query within ``tolerance_s`` outside the source's span takes the end pose; further out, or
    inside a source gap longer than ``max_gap_s``, it is invalid (``valid`` False, pose NaN).
    """
    ts = np.asarray(t_source, dtype=np.float64)
    ps = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    tq = np.asarray(t_query, dtype=np.float64)
    out = np.full((len(tq), 3), np.nan)
    if len(ts) == 0:
        return out, np.zeros(len(tq), dtype=bool)
    hi = np.clip(np.searchsorted(ts, tq, side="left"), 1, max(len(ts) - 1, 1))
    lo = hi - 1
    if len(ts) == 1:
        lo = hi = np.zeros(len(tq), dtype=np.int64)
    span = ts[hi] - ts[lo]
    frac = np.where(span > 0, (tq - ts[lo]) / np.where(span > 0, span, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    xy = ps[lo, :2] + frac[:, None] * (ps[hi, :2] - ps[lo, :2])
    theta = wrap_angle(ps[lo, 2] + frac * angle_diff(ps[hi, 2], ps[lo, 2]))
    inside = (tq >= ts[0] - tolerance_s) & (tq <= ts[-1] + tolerance_s)
    bridged = (tq < ts[0]) | (tq > ts[-1]) | (span <= max_gap_s)
    valid = inside & bridged
    out[valid] = np.column_stack([xy, theta])[valid]
    return out, valid


def nearest_within(t_source: ArrayLike, t_query: ArrayLike, tolerance_s: float) -> NDArray[np.int64]:
    """Index of the nearest source time for each query, or -1 when none is within ``tolerance_s``."""
    ts = np.asarray(t_source, dtype=np.float64)
    tq = np.asarray(t_query, dtype=np.float64)
    if len(ts) == 0:
        return np.full(len(tq), -1, dtype=np.int64)
    right = np.clip(np.searchsorted(ts, tq), 0, len(ts) - 1)
    left = np.clip(right - 1, 0, len(ts) - 1)
    pick = np.where(np.abs(ts[left] - tq) <= np.abs(ts[right] - tq), left, right)
    return np.where(np.abs(ts[pick] - tq) <= tolerance_s, pick, -1).astype(np.int64)


def _gaps(t: NDArray[np.float64], max_gap_s: float) -> list[tuple[float, float]]:
    if len(t) < 2:
        return []
    dt = np.diff(t)
    where = np.nonzero(dt > max_gap_s)[0]
    return [(float(t[i]), float(dt[i])) for i in where]


# ------------------------------------------------------------------ reading a bag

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
            kinds = {_base_type(c.msgtype) for c in by_topic[topic]}
            if not kinds <= set(_ACCEPTED[role]):
                raise ImportDataError(f"topic '{topic}' has type {', '.join(sorted(kinds))}, but {role} needs "
                                      f"{' or '.join(_ACCEPTED[role])}", path=self.label)
            if sum(c.msgcount for c in by_topic[topic]) == 0:
                raise ImportDataError(f"topic '{topic}' has no messages", path=self.label)
            roles[role] = by_topic[topic]
        if "odom" in roles and _base_type(roles["odom"][0].msgtype) == "tf2_msgs/TFMessage":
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
            t = _stamp_ns(msg, bag_ns) * 1e-9
            try:
                if role == "image":
                    _check_image(msg)
                    streams.image_t.append(t)
                elif role == "depth":
                    _check_depth(msg)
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
                elif role == "odom" and _base_type(connection.msgtype) == "nav_msgs/Odometry":
                    streams.odom_t.append(t)
                    streams.odom.append(_odometry_pose(msg))
                else:
                    for transform in msg.transforms:
                        key = (_strip(transform.header.frame_id), _strip(transform.child_frame_id))
                        pose = _transform_pose(transform)
                        if role == "tf_static":
                            streams.tf_static[key] = pose
                        else:
                            streams.tf.setdefault(key, []).append((_stamp_ns(transform, bag_ns) * 1e-9, pose))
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
            for start, gap in _gaps(np.sort(np.asarray(times, dtype=np.float64)), max_gap):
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
