"""The dataset contract: typed models for ``dataset.yaml`` and the lines of ``frames.jsonl``.

This is the public format other tools write (see ``docs/dataset-format.md``); keep it stable.
Unknown top-level keys in ``dataset.yaml`` and unknown frame keys are kept (``extra``), so a newer
writer never breaks an older reader.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator, model_validator

from vlmgloc.categories import Domain

__all__ = [
    "CameraModel",
    "SensorMount",
    "Extrinsics",
    "SequenceLists",
    "DatasetInfo",
    "SequenceEvent",
    "Scan",
    "Frame",
    "Domain",
    "FORMAT_VERSION",
    "MAX_POSITION_M",
    "KNOWN_FRAME_KEYS",
]

FORMAT_VERSION = 1
"""The newest ``dataset.yaml`` ``format_version`` this reader understands."""
MAX_POSITION_M = 1.0e7
"""Largest |x| or |y| of a pose (10 000 km): anything beyond is a unit or parsing error, not a building."""
StrictFloat = Annotated[float, Strict()]
"""A JSON number (an integer is fine); ``true`` and ``"1.0"`` are refused, not silently converted."""


class CameraModel(BaseModel):
    """A pinhole camera. Missing intrinsics are derived from ``hfov_deg`` and the image size."""

    model_config = ConfigDict(extra="allow")

    hfov_deg: float = Field(gt=0.0, lt=180.0)
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: float | None = Field(None, gt=0.0)
    fy: float | None = Field(None, gt=0.0)
    cx: float | None = None
    cy: float | None = None
    max_range_m: float = Field(10.0, gt=0.0)

    @model_validator(mode="after")
    def _fill_intrinsics(self) -> CameraModel:
        if self.fx is None:
            self.fx = 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2.0)
        if self.fy is None:
            self.fy = self.fx
        if self.cx is None:
            self.cx = 0.5 * self.width
        if self.cy is None:
            self.cy = 0.5 * self.height
        return self

    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` in pixels (the validator fills any that the data left out)."""
        if self.fx is None or self.fy is None or self.cx is None or self.cy is None:  # pragma: no cover
            raise ValueError("camera intrinsics were not filled in")
        return self.fx, self.fy, self.cx, self.cy

    def bearing_of_pixel(self, u: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Bearing (radians, counter-clockwise positive) of image column ``u``: ``atan((cx - u) / fx)``."""
        fx, _, cx, _ = self.intrinsics()
        return np.arctan((cx - np.asarray(u, dtype=np.float64)) / fx)

    def bearing_of_box(self, box: ArrayLike) -> NDArray[np.float64]:
        """Bearing of the centre of boxes ``[y1, x1, y2, x2]`` in 0-1000 normalized coordinates."""
        b = np.asarray(box, dtype=np.float64)
        u = 0.5 * (b[..., 1] + b[..., 3]) / 1000.0 * self.width
        return self.bearing_of_pixel(u)

    def pixel_of_bearing(self, bearing: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Image column of a bearing (inverse of :meth:`bearing_of_pixel`)."""
        fx, _, cx, _ = self.intrinsics()
        return cx - fx * np.tan(np.asarray(bearing, dtype=np.float64))


class SensorMount(BaseModel):
    """A sensor's pose in the robot (base) frame; the planar localizer uses ``x``, ``y`` and ``yaw``.

    ``yaw`` is the direction the sensor looks (a camera's optical axis, a lidar's 0-angle beam);
    ``z``, ``roll`` and ``pitch`` are kept for tools that need them (depth slicing, 3-D viewers).
    """

    model_config = ConfigDict(extra="allow")

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    frame: str | None = None

    @model_validator(mode="after")
    def _finite(self) -> SensorMount:
        for name in ("x", "y", "z", "roll", "pitch", "yaw"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        return self

    def planar(self) -> tuple[float, float, float]:
        """``(x, y, yaw)``: the mount as an SE(2) pose in the robot frame."""
        return (self.x, self.y, self.yaw)


class Extrinsics(BaseModel):
    """Optional ``dataset.yaml`` block: where the sensors sit on the robot (absent = at the robot's origin)."""

    model_config = ConfigDict(extra="allow")

    base_frame: str | None = None
    laser: SensorMount | None = None
    camera: SensorMount | None = None


class SequenceLists(BaseModel):
    """The sequences of a dataset by kind.

    ``mapping`` runs build the semantic map (they need ``gt``), ``test`` runs are localized and scored
    against their ``gt``, ``update`` runs are later runs of the building with odometry, scans and
    annotations but no ground truth (what a robot brings back from a shift; ``vlmgloc update-map``
    refreshes the map from them, and ignores any ``gt`` they hold).
    """

    model_config = ConfigDict(extra="forbid")

    mapping: list[str] = Field(default_factory=list)
    test: list[str] = Field(default_factory=list)
    update: list[str] = Field(default_factory=list)

    @field_validator("mapping", "test", "update")
    @classmethod
    def _names(cls, names: list[str]) -> list[str]:
        for name in names:
            if not name or "/" in name or "\\" in name or name in (".", ".."):
                raise ValueError(f"sequence name '{name}' must be a plain folder name")
        return names


class SequenceEvent(BaseModel):
    """Something that happened during a sequence, at time ``t`` (seconds, the frames' clock).

    ``kind: kidnap`` marks the robot being carried away unseen by odometry (the evaluation reports how
    each method recovers from it); other kinds are kept and ignored by vlmgloc.
    """

    model_config = ConfigDict(extra="allow")

    t: float
    kind: str = Field(min_length=1)

    @field_validator("t")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("event time t must be finite")
        return value


class DatasetInfo(BaseModel):
    """``dataset.yaml``."""

    model_config = ConfigDict(extra="allow")

    name: str
    domain: Domain
    camera: CameraModel
    sequences: SequenceLists
    map: str = "map.yaml"
    format_version: int = FORMAT_VERSION
    source: dict[str, Any] | str | None = Field(
        None, description="optional provenance (generator, version, seed, original files); reports quote it"
    )
    extrinsics: Extrinsics | None = None
    events: dict[str, list[SequenceEvent]] = Field(
        default_factory=dict, description="optional per-sequence events, e.g. {test_00: [{t: 75.0, kind: kidnap}]}"
    )

    @model_validator(mode="after")
    def _events_name_sequences(self) -> DatasetInfo:
        listed = set(self.sequences.mapping) | set(self.sequences.test) | set(self.sequences.update)
        unknown = sorted(set(self.events) - listed)
        if unknown:
            raise ValueError(f"events name sequence(s) {', '.join(unknown)} that the dataset does not list")
        return self

    @field_validator("format_version", mode="before")
    @classmethod
    def _known_version(cls, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"format_version must be an integer, got {value!r}")
        if not 1 <= value <= FORMAT_VERSION:
            raise ValueError(
                f"format_version {value} is not one this vlmgloc reads (1..{FORMAT_VERSION}): "
                "upgrade vlmgloc, or check the file"
            )
        return value


class Scan(BaseModel):
    """A planar range scan; ``None``/NaN ranges are no-returns.

    ``mount`` is the sensor's pose ``[x, y, yaw]`` in the robot frame when the scan was taken (beam
    angles are relative to it); absent, the dataset's ``extrinsics.laser`` applies, else the robot frame.
    """

    model_config = ConfigDict(extra="allow")

    angle_min: StrictFloat
    angle_increment: StrictFloat
    range_min: StrictFloat = Field(0.0, ge=0.0)
    range_max: StrictFloat = Field(gt=0.0)
    ranges: list[StrictFloat | None]
    angle_max: StrictFloat | None = None
    mount: tuple[float, float, float] | None = None

    @field_validator("mount", mode="before")
    @classmethod
    def _mount(cls, value: Any) -> tuple[float, float, float] | None:
        return None if value is None else _pose(value, "mount")

    @model_validator(mode="after")
    def _check(self) -> Scan:
        for name in ("angle_min", "angle_increment", "range_min", "range_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.angle_increment == 0.0 and len(self.ranges) > 1:
            raise ValueError("angle_increment must not be 0")
        if self.range_min >= self.range_max:
            raise ValueError(f"range_min ({self.range_min}) must be below range_max ({self.range_max})")
        if self.angle_max is not None and self.angle_increment != 0.0:
            expected = int(round((self.angle_max - self.angle_min) / self.angle_increment)) + 1
            if expected != len(self.ranges):
                raise ValueError(f"{len(self.ranges)} ranges, but angle_min/angle_max/angle_increment give {expected}")
        return self

    def _raw_ranges(self) -> NDArray[np.float64]:
        """The ranges as written, as float64 (null as NaN)."""
        return np.array([np.nan if v is None else v for v in self.ranges], dtype=np.float64)

    def ranges_array(self) -> NDArray[np.float64]:
        """Ranges as float64 with NaN for no-returns and for values outside [range_min, range_max)."""
        r = self._raw_ranges()
        with np.errstate(invalid="ignore"):
            r[~((r >= self.range_min) & (r < self.range_max))] = np.nan
        return r

    def no_return_mask(self) -> NDArray[np.bool_]:
        """Beams that saw nothing within ``range_max`` (null, NaN, +inf or at least ``range_max``); a
        value below ``range_min`` (or -inf) says something was too close, not that the ray was free."""
        r = self._raw_ranges()
        with np.errstate(invalid="ignore"):
            return np.isnan(r) | (r >= self.range_max)

    def angles(self) -> NDArray[np.float64]:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges), dtype=np.float64)


def _pose(value: Any, name: str) -> tuple[float, float, float]:
    if value is None:
        raise ValueError(f"{name} is null")
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ValueError(f"{name} must be [x, y, theta], got {_short(value)}")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(f"{name} must hold three numbers, got {_short(value)}")
    try:
        x, y, theta = (float(v) for v in value)  # three numbers, checked above
    except OverflowError:
        raise ValueError(f"{name} has a number too large: {_short(value)}") from None
    pose = (x, y, theta)
    if not all(math.isfinite(v) for v in pose):
        raise ValueError(f"{name} has NaN or infinite values: {_short(value)}")
    if max(abs(pose[0]), abs(pose[1])) > MAX_POSITION_M:
        raise ValueError(f"{name} position {_short(value)} is more than {MAX_POSITION_M:g} m from the origin")
    return pose


def _short(value: Any, limit: int = 60) -> str:
    try:
        text = repr(value)
    except ValueError:
        return "<a number too long to print>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


KNOWN_FRAME_KEYS = frozenset(
    {"t", "odom", "gt", "scan", "image", "depth", "annotation", "extra_annotations", "vlm", "vlm_last_attempt"}
)
"""Frame keys the contract defines or vlmgloc writes (others are kept, and reported once per sequence)."""


class Frame(BaseModel):
    """One line of ``frames.jsonl``."""

    model_config = ConfigDict(extra="allow")

    t: StrictFloat
    odom: tuple[float, float, float]
    gt: tuple[float, float, float] | None = None
    scan: Scan | None = None
    image: str | None = None
    depth: str | None = None
    annotation: dict[str, Any] | None = None
    extra_annotations: list[dict[str, Any]] | None = Field(
        None, description="further independent VLM passes over the same image (used for fine-tuning)"
    )

    @field_validator("t")
    @classmethod
    def _finite_time(cls, t: float) -> float:
        if not math.isfinite(t):
            raise ValueError("t must be finite")
        return t

    @field_validator("odom", mode="before")
    @classmethod
    def _odom(cls, value: Any) -> tuple[float, float, float]:
        return _pose(value, "odom")

    @field_validator("gt", mode="before")
    @classmethod
    def _gt(cls, value: Any) -> tuple[float, float, float] | None:
        return None if value is None else _pose(value, "gt")

    def odom_array(self) -> NDArray[np.float64]:
        return np.asarray(self.odom, dtype=np.float64)

    def to_json_dict(self) -> dict[str, Any]:
        """The frame as written to ``frames.jsonl`` (absent optional fields left out)."""
        return self.model_dump(mode="json", exclude_none=True)
