"""Aligning a bag's streams: clock offsets, sensor mounts from tf, and the frame plan (which messages pair).

Pure numpy over the first pass (:mod:`.read`); nothing is decoded or written here.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data.contract import SensorMount
from vlmgloc.data.rosbag.options import BagImportOptions
from vlmgloc.data.rosbag.read import FirstPass, Stream
from vlmgloc.data.rosbag.sync import interpolate_poses, nearest_within
from vlmgloc.data.rosbag.tf import OPTICAL_IN_BODY, TfTree, Transform, strip_frame
from vlmgloc.data.rosbag.topics import BagTopics
from vlmgloc.errors import ImportDataError
from vlmgloc.geometry import se2_relative

__all__ = [
    "FALLBACK_PERIOD_S",
    "Mounts",
    "Plan",
    "clock_notes",
    "extrinsics_from_tf",
    "flip_scan",
    "odometry_at",
    "synchronize",
    "tolerance",
]

FALLBACK_PERIOD_S = 0.1
"""The period assumed for a stream with a single message (its rate cannot be measured)."""


def clock_notes(first: FirstPass, options: BagImportOptions) -> list[str]:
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
            note = (
                f"clock: '{topic}' header stamps are {abs(skew):.2f} s {'later' if skew > 0 else 'earlier'} than "
                f"its receive times suggest (its lag {lag:+.3f} s, the topics' median {reference:+.3f} s); "
                f"if its clock is off, correct it with --time-offset {topic}={-skew:+.2f}"
            )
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
class Mounts:
    base: str
    laser: SensorMount | None = None
    laser_flipped: bool = False
    camera: SensorMount | None = None
    depth_optical: Transform | None = None
    notes: list[str] = field(default_factory=list)


def extrinsics_from_tf(first: FirstPass, topics: BagTopics) -> Mounts:
    base = strip_frame(topics.base_frame or first.odom_child or "base_link")
    mounts = Mounts(base=base)
    tree = first.tree
    scan_stream = first.streams.get("scan") or first.streams.get("pointcloud")
    if scan_stream is not None and scan_stream.frame_id:
        transform = _body_transform(tree, base, scan_stream.frame_id)
        if transform is None:
            mounts.notes.append(
                f"extrinsics: laser frame '{scan_stream.frame_id}' is not linked to '{base}' in tf; "
                "scans are taken as mounted at the robot's origin"
            )
        else:
            up = transform.rotation[:, 2]
            mounts.laser_flipped = bool(up[2] < -0.9)
            if abs(up[2]) < 0.9:
                tilt = math.degrees(math.acos(min(1.0, abs(up[2]))))
                mounts.notes.append(
                    f"extrinsics: laser '{scan_stream.frame_id}' is tilted {tilt:.0f} deg; its scan is used as planar"
                )
            mounts.laser = _mount(transform, scan_stream.frame_id)
            mounts.notes.append(
                f"extrinsics: laser '{scan_stream.frame_id}' at x {mounts.laser.x:+.3f} y "
                f"{mounts.laser.y:+.3f} m, yaw {math.degrees(mounts.laser.yaw):+.1f} deg in '{base}'"
                + (" (upside down: scan mirrored)" if mounts.laser_flipped else "")
            )
    camera_stream = first.streams.get("image") or first.streams.get("depth")
    if camera_stream is not None and camera_stream.frame_id:
        transform = _body_transform(tree, base, camera_stream.frame_id)
        if transform is None:
            mounts.notes.append(
                f"extrinsics: camera frame '{camera_stream.frame_id}' is not linked to '{base}' in tf; "
                "the camera is taken as looking forward from the robot's origin"
            )
        else:
            mounts.camera = _mount(transform, camera_stream.frame_id)
            mounts.notes.append(
                f"extrinsics: camera '{camera_stream.frame_id}' at x {mounts.camera.x:+.3f} y "
                f"{mounts.camera.y:+.3f} z {mounts.camera.z:+.3f} m, yaw "
                f"{math.degrees(mounts.camera.yaw):+.1f} deg in '{base}'"
            )
    depth_stream = first.streams.get("depth")
    if depth_stream is not None:
        body = _body_transform(tree, base, depth_stream.frame_id) if depth_stream.frame_id else None
        body = body or Transform()
        mounts.depth_optical = Transform(body.translation, body.rotation @ OPTICAL_IN_BODY)
    return mounts


def flip_scan(scan: dict[str, Any]) -> dict[str, Any]:
    """The scan of an upside-down laser as seen from above: angles negated, order reversed."""
    n = len(scan["ranges"])
    angle_max = scan["angle_min"] + (n - 1) * scan["angle_increment"]
    return {**scan, "angle_min": -angle_max, "ranges": list(reversed(scan["ranges"]))}


# ------------------------------------------------------------------ synchronization


@dataclass
class Plan:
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
    dropped: Counter[str]
    tolerances: dict[str, float]
    rates_hz: dict[str, float]

    def depth_ordinal(self, k: int) -> int:
        """The depth message of reference message ``k``: itself when depth is the reference, else its match."""
        if self.reference == "depth":
            return int(self.order[k])
        if self.depth_pick is None:
            raise ValueError("the plan has no depth stream")
        return int(self.depth_pick[k])

    def depth_motion_at(self, k: int) -> NDArray[np.float64]:
        """The robot's motion from reference message ``k`` to its depth image (zero when depth is the reference)."""
        if self.reference == "depth":
            return np.zeros(3)
        if self.depth_motion is None:
            raise ValueError("the plan has no depth motion (no depth scans asked for)")
        return self.depth_motion[k]

    def scan_match(self, k: int) -> tuple[int, NDArray[np.float64]]:
        """(scan message, the robot's motion from reference message ``k`` to it): the reference itself when
        scans are the reference."""
        if self.reference == "scan":
            return int(self.order[k]), np.zeros(3)
        if self.scan_pick is None or self.scan_motion is None:
            raise ValueError("the plan has no scan stream")
        return int(self.scan_pick[k]), self.scan_motion[k]


def tolerance(options: BagImportOptions, *streams: Stream | None) -> float:
    if options.sync_tolerance_s is not None:
        return options.sync_tolerance_s
    periods = [p for p in (s.period() for s in streams if s is not None) if p is not None]
    return 0.5 * (max(periods) if periods else FALLBACK_PERIOD_S)


def odometry_at(
    first: FirstPass, topics: BagTopics, base: str, times: NDArray[np.float64], tol: float, max_gap: float, label: Path
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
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


def _usual_beam_count(scans: list[dict[str, Any]]) -> int | None:
    return Counter(len(s["ranges"]) for s in scans).most_common(1)[0][0] if scans else None


def synchronize(
    first: FirstPass, topics: BagTopics, options: BagImportOptions, base: str, label: Path, depth_scan: bool
) -> Plan:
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
    odom_tol = tolerance(options, ref, odom_stream)
    ref_t = ref.times()
    order = np.argsort(ref_t, kind="stable")
    t = ref_t[order]
    odom, odom_ok = odometry_at(first, topics, base, t, odom_tol, options.max_gap_s, label)
    scan_pick = scan_motion = depth_pick = depth_motion = None
    scan_ok = depth_ok = motion_ok = depth_motion_ok = np.ones(len(t), dtype=bool)
    if scans is not None:
        tolerances["scan"] = tol = tolerance(options, ref, scans)
        scan_t = scans.times()
        scan_order = np.argsort(scan_t, kind="stable")
        nearest = nearest_within(scan_t[scan_order], t, tol)
        scan_pick = np.where(nearest >= 0, scan_order[np.maximum(nearest, 0)], -1)
        scan_ok = scan_pick >= 0
        at_scan, motion_ok = odometry_at(
            first,
            topics,
            base,
            np.where(scan_ok, scan_t[np.maximum(scan_pick, 0)], t),
            odom_tol,
            options.max_gap_s,
            label,
        )
        scan_motion = se2_relative(np.nan_to_num(odom), np.nan_to_num(at_scan))
    if depth is not None:
        tolerances["depth"] = tol = tolerance(options, ref, depth)
        depth_t = depth.times()
        depth_order = np.argsort(depth_t, kind="stable")
        nearest = nearest_within(depth_t[depth_order], t, tol)
        depth_pick = np.where(nearest >= 0, depth_order[np.maximum(nearest, 0)], -1)
        depth_ok = depth_pick >= 0
        if depth_scan:
            at_depth, depth_motion_ok = odometry_at(
                first,
                topics,
                base,
                np.where(depth_ok, depth_t[np.maximum(depth_pick, 0)], t),
                odom_tol,
                options.max_gap_s,
                label,
            )
            depth_motion = se2_relative(np.nan_to_num(odom), np.nan_to_num(at_depth))
    beams = _usual_beam_count(scans.items) if scans is not None else None
    ref_beams = _usual_beam_count(ref.items)
    dropped: Counter[str] = Counter()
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
        elif scans is not None and scan_pick is not None and len(scans.items[scan_pick[k]]["ranges"]) != beams:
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
    return Plan(
        reference,
        t,
        order,
        selected,
        odom,
        scan_pick,
        scan_motion,
        depth_pick,
        depth_motion,
        dropped,
        tolerances,
        rates,
    )
