"""CARMEN log files (the classic Radish laser logs) -> the dataset contract.

A CARMEN log is one message per line. We read ``FLASER`` (front laser with poses)::

    FLASER n r1 .. rn x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp

and ``PARAM`` lines; ``RLASER`` (rear laser) lines are counted and left out (a 2D localizer reads
one scan per frame), as are ``ODOM``, ``NEFF``, ``SYNC`` and other messages. Beam angles follow
CARMEN's own log reader (``carmen_string_to_laser_laser_message_orig``): the first beam is at -90
degrees and the step is 1 degree for 180/181 beams, 0.5 degrees for 360/361 beams, 0.25 degrees for
400/401 beams, else ``pi / (n - 1)``. Ranges at or above the sensor's no-return value (50 m, or
81.9 m for SICK LMS in centimetre mode; anything ``>= max_range_m - 0.01``) and non-positive ones
become no-returns (``null``).

The Radish ``*-corrected.log`` files store the SLAM-corrected pose in *both* pose fields, so there
is no real odometry: :func:`import_carmen` keeps the corrected pose as ground truth and synthesizes
drifting odometry from it (:mod:`vlmgloc.odometry`, seeded). Some logs' timestamps are
printed with six significant digits (``1.13486e+09``: a 10 000 s resolution) and cannot order the
scans; with ``clock="auto"`` such a log gets a motion clock instead (each step takes
``max(trans / 0.3 m/s, |rotation| / 0.5 rad/s, 0.1 s)``), and the import says so.
"""

from __future__ import annotations

import gzip
import logging
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TextIO

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.contract import CameraModel
from vlmgloc.data.dataset import Dataset
from vlmgloc.data.writer import DatasetWriter
from vlmgloc.errors import ImportDataError
from vlmgloc.geometry import angle_diff, wrap_angle
from vlmgloc.maps import OccupancyMap
from vlmgloc.maps.gridmap import GridMappingConfig, build_occupancy_map
from vlmgloc.odometry import OdometryNoise, synthesize_odometry

__all__ = [
    "CarmenLog",
    "CarmenReadReport",
    "CarmenImportSummary",
    "Clock",
    "carmen_beam_angles",
    "read_carmen_log",
    "motion_clock",
    "choose_chunks",
    "import_carmen",
    "NOMINAL_CAMERA",
]

log = logging.getLogger(__name__)

Clock = Literal["auto", "log", "motion"]

NOMINAL_CAMERA: dict[str, Any] = {"hfov_deg": 60.0, "width": 640, "height": 480, "max_range_m": 10.0}
"""The contract needs a camera block; laser logs have no camera, so a nominal one is written."""

MAX_REPORTED_PROBLEMS = 5
MOTION_CLOCK_SPEED_MPS = 0.3
MOTION_CLOCK_TURN_RATE_RADPS = 0.5
MOTION_CLOCK_MIN_STEP_S = 0.1
_DEGENERATE_TIME_SHARE = 0.05
"""``clock="auto"`` switches to the motion clock when more scans than this share are not after their predecessor."""

_MESSAGE_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")
"""Other well-formed message names (ODOM, NEFF, SYNC, TRUEPOS, ...) are counted and left out."""


def carmen_beam_angles(n_beams: int) -> tuple[float, float]:
    """``(angle_min, angle_increment)`` of an n-beam FLASER scan, as CARMEN's log reader sets them."""
    if n_beams <= 0:
        raise ImportDataError(f"a laser scan needs at least one beam, got {n_beams}")
    if n_beams in (180, 181):
        step = math.pi / 180.0
    elif n_beams in (360, 361):
        step = math.pi / 360.0
    elif n_beams in (400, 401):
        step = math.pi / 720.0
    else:
        step = math.pi / max(n_beams - 1, 1)
    return -0.5 * math.pi, step


@dataclass
class CarmenReadReport:
    """What reading a log kept, dropped and why (first few problems with ``file:line``)."""

    messages: Counter[str] = field(default_factory=Counter)
    malformed: int = 0
    problems: list[str] = field(default_factory=list)
    time_dropped: int = 0
    echo_odom: int = 0
    rear_laser_ignored: int = 0
    angles_wrapped: int = 0
    no_returns: int = 0
    beams: int = 0
    clock: str = "log"
    beam_count_mismatch: int = 0

    def note(self, path: Path, line: int, message: str) -> None:
        self.malformed += 1
        if len(self.problems) < MAX_REPORTED_PROBLEMS:
            self.problems.append(f"{path}:{line}: {message}")

    def lines(self) -> list[str]:
        """A human-readable summary, one fact per line."""
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.messages.items()))
        out = [f"messages: {kinds}"]
        if self.malformed:
            out.append(f"{self.malformed} malformed line(s) skipped; first: " + "; ".join(self.problems))
        if self.time_dropped:
            out.append(f"{self.time_dropped} scan(s) with a duplicate or backwards timestamp dropped")
        if self.beam_count_mismatch:
            out.append(f"{self.beam_count_mismatch} scan(s) with a different beam count dropped")
        if self.echo_odom:
            out.append(f"{self.echo_odom} echo ODOM line(s) with a zero timestamp ignored (all ODOM lines are ignored)")
        if self.rear_laser_ignored:
            out.append(f"{self.rear_laser_ignored} RLASER line(s) ignored (front laser only)")
        if self.angles_wrapped:
            out.append(f"{self.angles_wrapped} pose angle(s) outside (-pi, pi] wrapped")
        if self.beams:
            out.append(
                f"{self.no_returns} of {self.beams} beams are no-returns ({100.0 * self.no_returns / self.beams:.1f} %)"
            )
        out.append(f"clock: {self.clock}")
        return out


@dataclass
class CarmenLog:
    """The front-laser scans of a log, as arrays (time order, one row per scan).

    Attributes:
        path: the log file.
        t: (N,) seconds from the first kept scan.
        poses: (N, 3) laser poses (corrected, map frame), angles wrapped.
        log_odom: (N, 3) the log's second pose field (equal to ``poses`` in corrected logs).
        ranges: (N, B) metres, NaN for no-return.
        lines: (N,) line numbers in the log file.
        angle_min, angle_increment: beam angles (radians).
        max_range_m: the no-return value the ranges were cut at.
        time_offset_s: the log timestamp of the first kept scan (0 with the motion clock).
        params: the log's PARAM lines (name -> value string).
        report: what was kept and dropped.
    """

    path: Path
    t: NDArray[np.float64]
    poses: NDArray[np.float64]
    log_odom: NDArray[np.float64]
    ranges: NDArray[np.float64]
    lines: NDArray[np.int64]
    angle_min: float
    angle_increment: float
    max_range_m: float
    time_offset_s: float
    params: dict[str, str]
    report: CarmenReadReport

    def __len__(self) -> int:
        return len(self.t)

    @property
    def angles(self) -> NDArray[np.float64]:
        return self.angle_min + self.angle_increment * np.arange(self.ranges.shape[1], dtype=np.float64)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def path_length_m(self) -> float:
        return float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum()) if len(self.t) > 1 else 0.0


def _open_text(path: Path) -> TextIO:
    with path.open("rb") as probe:
        magic = probe.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="latin-1", errors="replace")
    return path.open("r", encoding="latin-1", errors="replace")


def motion_clock(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """Timestamps for poses with no usable clock: each step lasts as long as a slow robot needs."""
    if len(poses) == 0:
        return np.zeros(0)
    step = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    turn = np.abs(angle_diff(poses[1:, 2], poses[:-1, 2]))
    dt = np.maximum.reduce(
        [
            step / MOTION_CLOCK_SPEED_MPS,
            turn / MOTION_CLOCK_TURN_RATE_RADPS,
            np.full(len(step), MOTION_CLOCK_MIN_STEP_S),
        ]
    )
    return np.concatenate([[0.0], np.cumsum(dt)])


def _is_zero(text: str) -> bool:
    try:
        return float(text) == 0.0
    except ValueError:
        return False


def _parse_laser(fields: list[str]) -> tuple[NDArray[np.float64], list[float], float]:
    """Ranges, the six pose values and the timestamp of a FLASER line (ValueError if malformed)."""
    n = int(fields[1])
    if n <= 0 or n > 10_000:
        raise ValueError(f"implausible beam count {n}")
    if len(fields) < n + 9:
        raise ValueError(f"{len(fields)} fields, but {n} beams need at least {n + 9}")
    ranges = np.asarray(fields[2 : 2 + n], dtype=np.float64)
    tail = [float(v) for v in fields[2 + n : 2 + n + 7]]
    if not all(math.isfinite(v) for v in tail) or not np.all(np.isfinite(ranges)):
        raise ValueError("NaN or infinite value")
    return ranges, tail[:6], tail[6]


def read_carmen_log(path: str | Path, clock: Clock = "auto", max_range_m: float = 50.0) -> CarmenLog:
    """Read the FLASER scans of a CARMEN log (plain or gzip-compressed).

    Args:
        path: the ``.log`` or ``.log.gz`` file.
        clock: ``log`` uses the log's timestamps (a scan not after the previous one is dropped with a
            counted warning); ``motion`` derives time from the motion (:func:`motion_clock`);
            ``auto`` uses the log's unless more than 5 % of the scans would be dropped.
        max_range_m: ranges at or above ``max_range_m - 0.01`` are no-returns (NaN).
    """
    path = Path(path)
    if not path.is_file():
        raise ImportDataError("CARMEN log not found", path=path)
    if clock not in ("auto", "log", "motion"):
        raise ImportDataError(f"unknown clock '{clock}' (auto, log or motion)", path=path)
    report = CarmenReadReport()
    params: dict[str, str] = {}
    rows_ranges: list[NDArray[np.float64]] = []
    rows_pose: list[list[float]] = []
    rows_t: list[float] = []
    rows_line: list[int] = []
    n_beams: int | None = None
    try:
        with _open_text(path) as handle:
            for number, raw in enumerate(handle, start=1):
                fields = raw.split()
                if not fields or fields[0].startswith("#"):
                    continue
                kind = fields[0]
                if not _MESSAGE_NAME.match(kind):
                    report.note(path, number, f"not a CARMEN message: {kind[:20]!r}")
                    continue
                report.messages[kind] += 1
                if kind == "PARAM":
                    if len(fields) >= 3:
                        params[fields[1]] = fields[2]
                    continue
                if kind == "ODOM":
                    if len(fields) >= 8 and _is_zero(fields[7]):
                        report.echo_odom += 1
                    continue
                if kind == "RLASER":
                    report.rear_laser_ignored += 1
                    continue
                if kind != "FLASER":
                    continue
                try:
                    ranges, pose_values, stamp = _parse_laser(fields)
                except (ValueError, IndexError) as error:
                    report.note(path, number, f"malformed FLASER line: {error}")
                    continue
                if n_beams is None:
                    n_beams = len(ranges)
                elif len(ranges) != n_beams:
                    report.beam_count_mismatch += 1
                    continue
                rows_ranges.append(ranges)
                rows_pose.append(pose_values)
                rows_t.append(stamp)
                rows_line.append(number)
    except (OSError, EOFError, gzip.BadGzipFile) as error:
        raise ImportDataError(f"cannot read CARMEN log: {error}", path=path) from None
    if not rows_t:
        found = ", ".join(f"{k} {v}" for k, v in sorted(report.messages.items())) or "no CARMEN messages at all"
        bad = f"; {report.malformed} malformed line(s), first: {report.problems[0]}" if report.problems else ""
        raise ImportDataError(f"no usable FLASER scans in this log (found: {found}{bad})", path=path)
    values = np.asarray(rows_pose, dtype=np.float64)
    t = np.asarray(rows_t, dtype=np.float64)
    ranges = np.vstack(rows_ranges)
    lines = np.asarray(rows_line, dtype=np.int64)
    poses, odom = values[:, :3].copy(), values[:, 3:6].copy()
    outside = (poses[:, 2] <= -math.pi) | (poses[:, 2] > math.pi)
    report.angles_wrapped = int(outside.sum())
    poses[:, 2] = wrap_angle(poses[:, 2])
    odom[:, 2] = wrap_angle(odom[:, 2])

    not_after = np.concatenate([[False], t[1:] <= np.maximum.accumulate(t)[:-1]])
    use_log = clock == "log" or (clock == "auto" and not_after.mean() <= _DEGENERATE_TIME_SHARE)
    if use_log:
        keep = ~not_after
        report.time_dropped = int(not_after.sum())
        if report.time_dropped:
            first = ", ".join(f"{path}:{n}" for n in lines[not_after][:MAX_REPORTED_PROBLEMS])
            log.warning(
                "%s: %d scan(s) with a duplicate or backwards timestamp dropped (first: %s)",
                path,
                report.time_dropped,
                first,
            )
        t, poses, odom, ranges, lines = t[keep], poses[keep], odom[keep], ranges[keep], lines[keep]
        offset = float(t[0])
        t = t - offset
        report.clock = "log"
    else:
        log.warning(
            "%s: %d of %d scan timestamps are not after their predecessor (printed with too few "
            "digits?); using a motion clock (%.1f m/s, %.1f rad/s) instead",
            path,
            int(not_after.sum()),
            len(t),
            MOTION_CLOCK_SPEED_MPS,
            MOTION_CLOCK_TURN_RATE_RADPS,
        )
        t = motion_clock(poses)
        offset = 0.0
        report.clock = "motion"

    no_return = (ranges >= max_range_m - 0.01) | (ranges <= 0.0)
    report.no_returns = int(no_return.sum())
    report.beams = int(ranges.size)
    ranges = np.where(no_return, np.nan, ranges)
    if report.malformed:
        log.warning("%s: %d malformed line(s) skipped; first: %s", path, report.malformed, "; ".join(report.problems))
    angle_min, step = carmen_beam_angles(ranges.shape[1])
    return CarmenLog(
        path=path,
        t=t,
        poses=poses,
        log_odom=odom,
        ranges=ranges,
        lines=lines,
        angle_min=angle_min,
        angle_increment=step,
        max_range_m=float(max_range_m),
        time_offset_s=offset,
        params=params,
        report=report,
    )


def choose_chunks(
    t: NDArray[np.float64], n_chunks: int, length_s: float, rng: np.random.Generator
) -> list[tuple[int, int]]:
    """``n_chunks`` index ranges ``[start, stop)`` of ``length_s`` seconds at random start times.

    Start times are drawn uniformly over the part of the log that leaves a whole chunk after them;
    chunks may overlap. A log shorter than one chunk gives one chunk, the whole log.
    """
    if n_chunks <= 0 or len(t) == 0:
        return []
    span = float(t[-1] - t[0])
    if span <= length_s:
        return [(0, len(t))]
    starts = np.sort(rng.uniform(t[0], t[-1] - length_s, size=n_chunks))
    out = []
    for s in starts:
        i = int(np.searchsorted(t, s, side="left"))
        j = int(np.searchsorted(t, t[i] + length_s, side="right"))
        out.append((i, max(j, i + 2)))
    return out


@dataclass
class CarmenImportSummary:
    """What :func:`import_carmen` wrote."""

    dataset: Dataset
    log: CarmenLog
    map: OccupancyMap
    chunks: list[tuple[str, float, float, int]]
    mapping_frames: int

    def lines(self) -> list[str]:
        m = self.map
        occupied = int(m.occupied_mask.sum())
        out = [
            f"{self.log.path.name}: {len(self.log)} scans x {self.log.ranges.shape[1]} beams, "
            f"{self.log.duration_s:.0f} s, {self.log.path_length_m:.0f} m travelled",
            *self.log.report.lines(),
            f"map: {m.width}x{m.height} cells @ {m.resolution} m, {m.free_area_m2:.0f} m^2 free, {occupied} occupied cells",
            f"sequences: mapping ({self.mapping_frames} frames), {len(self.chunks)} test chunks "
            f"({', '.join(str(c[3]) for c in self.chunks[:5])}{' ...' if len(self.chunks) > 5 else ''} frames)",
        ]
        return out


def _frames(log_data: CarmenLog, odom: NDArray[np.float64], index: NDArray[np.int64]) -> list[dict[str, Any]]:
    frames = []
    for i in index:
        frames.append(
            {
                "t": float(log_data.t[i]),
                "odom": [float(v) for v in odom[i]],
                "gt": [float(v) for v in log_data.poses[i]],
                "scan": {
                    "angle_min": log_data.angle_min,
                    "angle_increment": log_data.angle_increment,
                    "range_min": 0.0,
                    "range_max": log_data.max_range_m,
                    "ranges": [None if not math.isfinite(r) else round(float(r), 4) for r in log_data.ranges[i]],
                },
                "source_line": int(log_data.lines[i]),
            }
        )
    return frames


def import_carmen(
    log_path: str | Path,
    out: str | Path,
    *,
    every: int = 1,
    seed: int = 0,
    mapping: GridMappingConfig | None = None,
    n_chunks: int = 20,
    chunk_length_s: float = 90.0,
    noise: OdometryNoise | None = None,
    clock: Clock = "auto",
    max_range_m: float = 50.0,
    name: str | None = None,
) -> CarmenImportSummary:
    """Import a CARMEN log as a dataset: a built map, the whole log as mapping sequence, test chunks.

    Args:
        log_path: the CARMEN log (``.log`` or ``.log.gz``).
        out: the dataset folder to write.
        every: keep every Nth scan in the written sequences (the map always uses every scan).
        seed: seeds the synthesized odometry and the chunk start times.
        mapping: grid mapping parameters (resolution and inverse sensor model).
        n_chunks: number of test sequences.
        chunk_length_s: duration of each test sequence.
        noise: odometry drift model (default :class:`OdometryNoise`).
        clock, max_range_m: see :func:`read_carmen_log`.
        name: dataset name (default: the log's file name without ``.log[.gz]``).
    """
    if every < 1:
        raise ImportDataError(f"--every must be at least 1, got {every}")
    if chunk_length_s <= 0:
        raise ImportDataError(f"chunk length must be positive, got {chunk_length_s}")
    mapping = mapping or GridMappingConfig()
    noise = noise or OdometryNoise()
    log_data = read_carmen_log(log_path, clock=clock, max_range_m=max_range_m)
    occupancy = build_occupancy_map(log_data.poses, log_data.ranges, log_data.angles, mapping)
    rng = np.random.default_rng(seed)
    odom = synthesize_odometry(log_data.poses, noise, rng)
    kept = np.arange(0, len(log_data), every, dtype=np.int64)
    stem = Path(log_path).name
    for suffix in (".gz", ".log"):
        stem = stem.removesuffix(suffix)
    source = {
        "format": "carmen",
        "log": Path(log_path).name,
        "clock": log_data.report.clock,
        "time_offset_s": log_data.time_offset_s,
        "gt": "corrected laser pose from the log",
        "odom": "synthesized from gt with the odometry motion model (corrected logs hold no raw odometry)",
        "odometry_noise": noise.model_dump(),
        "seed": seed,
        "every": every,
        "chunk_length_s": chunk_length_s,
        "grid_mapping": {k: getattr(mapping, k) for k in mapping.__dataclass_fields__},
    }
    writer = DatasetWriter(
        out, name or stem, "lab", CameraModel.model_validate(NOMINAL_CAMERA), occupancy, extra={"source": source}
    )
    writer.write_sequence("mapping", _frames(log_data, odom, kept), kind="mapping")
    chunks = []
    for number, (i, j) in enumerate(choose_chunks(log_data.t[kept], n_chunks, chunk_length_s, rng)):
        index = kept[i:j]
        seq = f"chunk_{number:02d}"
        writer.write_sequence(seq, _frames(log_data, odom, index), kind="test")
        chunks.append((seq, float(log_data.t[index[0]]), float(log_data.t[index[-1]]), len(index)))
    dataset = writer.close()
    return CarmenImportSummary(dataset=dataset, log=log_data, map=occupancy, chunks=chunks, mapping_frames=len(kept))
