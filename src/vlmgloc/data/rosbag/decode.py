"""ROS message decoding: pure functions from deserialized ``rosbags`` messages to arrays and contract values.

Nothing here opens a bag; each function takes one message (any object with the ROS fields) and
raises ``ValueError`` with a plain reason when it cannot be decoded (the importer adds bag and topic).
"""

from __future__ import annotations

import functools
import io
import logging
import math
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.contract import CameraModel
from vlmgloc.geometry import quaternion_to_yaw

__all__ = [
    "IMAGE_ENCODINGS",
    "DEPTH_ENCODINGS",
    "CloudSlice",
    "base_type",
    "stamp_ns",
    "decode_image",
    "decode_compressed_image",
    "decode_depth",
    "camera_from_info",
    "laserscan_to_scan",
    "scan_span_disagreement",
    "warn_if_scan_span_disagrees",
    "pointcloud_to_scan",
    "check_image",
    "check_depth",
    "odometry_pose",
]

IMAGE_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def base_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` and ``sensor_msgs/Image`` -> ``sensor_msgs/Image``."""
    return msgtype.replace("/msg/", "/")


def stamp_ns(msg: Any, bag_ns: int) -> int:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return bag_ns
    ns = int(stamp.sec) * 1_000_000_000 + int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))
    return ns if ns > 0 else bag_ns


_Pixel = TypeVar("_Pixel", bound=np.generic)


def _pixels(msg: Any, dtype: type[_Pixel], channels: int) -> NDArray[_Pixel]:
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize * channels
    data = np.asarray(msg.data, dtype=np.uint8)
    if height <= 0 or width <= 0:
        raise ValueError(f"empty image {width}x{height}")
    if step < width * item or data.size < step * height:
        raise ValueError(
            f"{data.size} bytes do not hold {height} rows of step {step} for {width} pixels of {item} bytes"
        )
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


def scan_span_disagreement(msg: Any) -> str | None:
    """Why a ``sensor_msgs/LaserScan``'s ranges count disagrees with ``angle_min..angle_max`` at its
    ``angle_increment`` by more than one beam (None when they agree or cannot be compared)."""
    if getattr(msg, "angle_max", None) is None:
        return None
    n = len(msg.ranges)
    lo, hi, step = float(msg.angle_min), float(msg.angle_max), float(msg.angle_increment)
    if n == 0 or not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(step)) or step == 0.0:
        return None
    if abs(lo + (n - 1) * step - hi) <= 1.01 * abs(step) + 1e-9:
        return None
    beams = int(round((hi - lo) / step)) + 1
    return (
        f"a LaserScan has {n} ranges, but angle_min {lo:.4f} to angle_max {hi:.4f} rad at angle_increment "
        f"{step:.6f} is {beams} beams; the bearings used are angle_min + i * angle_increment"
    )


@functools.lru_cache(maxsize=64)
def _warn_once(text: str) -> None:
    logging.getLogger(__name__).warning("%s", text)


def warn_if_scan_span_disagrees(msg: Any) -> None:
    """Log :func:`scan_span_disagreement` once per distinct message geometry (not once per scan)."""
    text = scan_span_disagreement(msg)
    if text is not None:
        _warn_once(text)


def laserscan_to_scan(msg: Any) -> dict[str, Any]:
    """A ``sensor_msgs/LaserScan`` as a contract scan (ValueError for a range or angle step that is not one).

    The one LaserScan converter: the importer, ``localize-bag`` and the ROS node all read scans through it.
    inf/NaN, values below ``range_min`` and values at or above ``range_max`` (what many drivers send
    for no return) become ``None``.
    """
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    range_min, range_max = max(float(msg.range_min), 0.0), float(msg.range_max)
    if not (math.isfinite(range_max) and range_max > range_min):
        raise ValueError(f"laser scan has range_min {msg.range_min} and range_max {msg.range_max}")
    if not (math.isfinite(msg.angle_increment) and msg.angle_increment != 0.0):
        raise ValueError(f"laser scan has angle_increment {msg.angle_increment}")
    if not math.isfinite(msg.angle_min):
        raise ValueError(f"laser scan has angle_min {msg.angle_min}")
    warn_if_scan_span_disagrees(msg)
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


_POINTFIELD_TYPES = {
    1: np.int8,
    2: np.uint8,
    3: np.int16,
    4: np.uint16,
    5: np.int32,
    6: np.uint32,
    7: np.float32,
    8: np.float64,
}


def pointcloud_to_scan(msg: Any, config: CloudSlice = CloudSlice()) -> dict[str, Any]:
    """A horizontal slice of a ``sensor_msgs/PointCloud2`` as a contract scan: nearest point per bearing bin."""
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in ("x", "y", "z") if name not in fields]
    if missing:
        raise ValueError(f"point cloud has no {', '.join(missing)} field (has: {', '.join(fields) or 'none'})")
    order: Literal[">", "<"] = ">" if msg.is_bigendian else "<"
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
    keep = (
        np.isfinite(x)
        & np.isfinite(y)
        & np.isfinite(z)
        & (np.abs(z - config.z_center_m) < config.z_band_m)
        & (planar >= config.range_min_m)
        & (planar < config.range_max_m)
    )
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


def check_image(msg: Any) -> None:
    """Fail early (before anything is written) on an image this importer cannot decode."""
    if hasattr(msg, "format"):
        decode_compressed_image(msg)
    elif str(msg.encoding) not in IMAGE_ENCODINGS:
        raise ValueError(f"unsupported image encoding '{msg.encoding}' (supported: {', '.join(IMAGE_ENCODINGS)})")


def check_depth(msg: Any) -> None:
    if hasattr(msg, "format"):
        fmt = str(msg.format)
        if "compressedDepth" not in fmt or "16UC1" not in fmt:
            raise ValueError(f"unsupported compressed depth format '{fmt}' (supported: '16UC1; compressedDepth png')")
    elif str(msg.encoding) not in DEPTH_ENCODINGS:
        raise ValueError(f"unsupported depth encoding '{msg.encoding}' (supported: {', '.join(DEPTH_ENCODINGS)})")


def odometry_pose(msg: Any) -> tuple[float, float, float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return float(p.x), float(p.y), float(quaternion_to_yaw([q.x, q.y, q.z, q.w]))
