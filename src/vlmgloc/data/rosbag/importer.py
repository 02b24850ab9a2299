"""A ROS1 / ROS2 bag -> one sequence of a dataset (new or existing), with the ``rosbags`` package.

The steps of :func:`import_bag`, each a function of this package:

1. **target** (:mod:`.target`): the dataset in ``out`` is opened when it exists (the bag becomes one more
   sequence; a name clash is an error unless ``replace``) or created from ``map_yaml``;
2. **topics** (:mod:`.topics`, :mod:`.read`): roles left unset are detected by message type;
3. **first pass** (:mod:`.read`): stamps, scans, odometry, tf, camera info and image sizes (no pixels);
4. **clocks** (:mod:`.align`): each topic's header stamps against the bag's receive times; a topic whose
   lag differs from the others' median by more than ``clock_warning_s`` is warned about
   (``time_offsets`` corrects);
5. **extrinsics** (:mod:`.align`): the laser and camera mounts in the base frame from tf (``/tf_static``);
6. **sync** (:mod:`.align`): frames follow the reference stream (images, else scans, else depth); each takes the
   nearest scan and depth image within half the slower of the two periods (or ``sync_tolerance_s``)
   and odometry interpolated at its stamp; a scan taken at another time gets the robot's motion
   between the two stamps folded into its ``mount``; every dropped frame is counted with its reason;
7. **second pass** (here): the chosen images and depth images are written (and depth -> scan when asked);
8. **ground truth** from a TUM file, a pose topic or a tf chain, interpolated at the frame stamps;
9. **write**: frames into a temporary folder renamed into place, then ``dataset.yaml``.
"""

from __future__ import annotations

import logging
import shutil
from collections import Counter
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain, choices
from vlmgloc.data.contract import CameraModel, Extrinsics
from vlmgloc.data.dataset import DATASET_FILE, Dataset
from vlmgloc.data.depth_scan import depth_to_scan
from vlmgloc.data.rosbag.align import (
    FALLBACK_PERIOD_S,
    Mounts,
    Plan,
    clock_notes,
    extrinsics_from_tf,
    flip_scan,
    synchronize,
    tolerance,
)
from vlmgloc.data.rosbag.decode import decode_compressed_image, decode_depth, decode_image
from vlmgloc.data.rosbag.options import BagImportOptions, parse_time_offsets
from vlmgloc.data.rosbag.read import (
    FirstPass,
    MessageTally,
    bag_label,
    counted_messages,
    open_reader,
    read_first_pass,
    resolve_topics,
)
from vlmgloc.data.rosbag.sync import find_gaps, interpolate_poses
from vlmgloc.data.rosbag.target import Target, check_clash, choose_kind, dataset_info, open_target
from vlmgloc.data.rosbag.tf import OPTICAL_IN_BODY, Transform
from vlmgloc.data.rosbag.topics import BagTopics
from vlmgloc.data.tum import read_tum
from vlmgloc.data.writer import write_dataset_info, write_frames
from vlmgloc.errors import ImportDataError
from vlmgloc.geometry import se2_compose
from vlmgloc.maps import save_map

__all__ = ["BagTopics", "BagImportOptions", "BagImportSummary", "import_bag", "parse_time_offsets"]

log = logging.getLogger(__name__)

NO_IMAGE_CAMERA: dict[str, Any] = {"hfov_deg": 60.0, "width": 640, "height": 480, "max_range_m": 10.0}
"""The contract needs a camera block; a bag without images gets this nominal one."""

_DEFAULT_TOPICS = BagTopics()
_DEFAULT_OPTIONS = BagImportOptions()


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
    dropped: Counter[str]
    gaps: list[str]
    camera: CameraModel
    duration_s: float
    tolerances: dict[str, float] = field(default_factory=dict)
    rates_hz: dict[str, float] = field(default_factory=dict)
    clock: list[str] = field(default_factory=list)
    extrinsics: list[str] = field(default_factory=list)
    action: str = "created"
    gt_source: str | None = None
    without_gt: int = 0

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
        out.append(
            f"{self.written} of {self.candidates} {self.reference} frames written to {self.kind} sequence "
            f"'{self.sequence}' ({self.duration_s:.1f} s; kind {self.kind_reason}; dataset {self.action})"
        )
        if self.dropped:
            out.append("dropped: " + ", ".join(f"{n} {why}" for why, n in self.dropped.most_common()))
        if self.gt_source is not None:
            out.append(
                f"ground truth from {self.gt_source}: {self.written - self.without_gt} frames"
                + (f", {self.without_gt} outside it (written without gt)" if self.without_gt else "")
            )
        out.extend(self.gaps)
        c = self.camera
        out.append(
            f"camera: {c.width}x{c.height}, fx {c.fx:.1f}, fy {c.fy:.1f}, cx {c.cx:.1f}, cy {c.cy:.1f}, "
            f"hfov {c.hfov_deg:.1f} deg, max range {c.max_range_m:g} m"
        )
        return out


# ------------------------------------------------------------------ second pass: pixels


def _write_pixels(
    reader: Any, topic: str, role: str, chosen: dict[int, str], folder: Path, label: Path, on_depth: Any = None
) -> dict[int, str]:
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
    tally = MessageTally.of(connections)  # checked in the first pass; here a damaged chunk just ends the topic
    for ordinal, (connection, _, raw) in enumerate(counted_messages(reader, connections, tally)):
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


# ------------------------------------------------------------------ ground truth


def _ground_truth(
    first: FirstPass,
    topics: BagTopics,
    options: BagImportOptions,
    gt_tum: str | Path | None,
    t: NDArray[np.float64],
    label: Path,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], str] | None:
    sources = [
        s
        for s in (
            gt_tum is not None and "TUM",
            topics.gt is not None and "topic",
            options.gt_frames is not None and "tf",
        )
        if s
    ]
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
        tol = tolerance(options, stream)
        poses, ok = interpolate_poses(gt_t[keep], poses[keep], t, tol, options.max_gap_s)
        return poses, ok, f"'{topics.gt}'"
    assert options.gt_frames is not None  # the one source left (checked above)
    parent, child = options.gt_frames
    tol = options.sync_tolerance_s if options.sync_tolerance_s is not None else 0.5 * ref_period
    try:
        poses, ok = first.tree.planar_poses(parent, child, t, tol, options.max_gap_s)
    except KeyError as error:
        raise ImportDataError(str(error.args[0]), path=label) from None
    return poses, ok, f"tf {parent} -> {child}"


# ------------------------------------------------------------------ the import


def _check_options(options: BagImportOptions, label: Path) -> None:
    if (
        options.every < 1
        or options.max_gap_s <= 0
        or (options.sync_tolerance_s is not None and options.sync_tolerance_s < 0)
    ):
        raise ImportDataError(
            f"need every >= 1, sync tolerance >= 0 and max gap > 0, got {options.every}, "
            f"{options.sync_tolerance_s}, {options.max_gap_s}",
            path=label,
        )
    if options.camera_max_range_m is not None and not options.camera_max_range_m > 0:
        raise ImportDataError(f"--max-range must be positive, got {options.camera_max_range_m}", path=label)
    if options.domain is not None and options.domain not in tuple(Domain):
        raise ImportDataError(f"--domain must be {choices(Domain)}, got '{options.domain}'", path=label)
    try:
        options.depth_slice.check()
    except ValueError as error:
        raise ImportDataError(str(error), path=label) from None


def _camera(first: FirstPass, topics: BagTopics, options: BagImportOptions, target: Target, label: Path) -> CameraModel:
    if options.camera_max_range_m is not None:
        max_range = options.camera_max_range_m
    elif target.existing is not None:
        max_range = target.existing.camera.max_range_m
    else:
        max_range = 10.0
    if (topics.image is None and topics.depth is None) or topics.camera_info is None:
        return CameraModel.model_validate({**NO_IMAGE_CAMERA, "max_range_m": max_range})
    if topics.camera_info not in first.cameras:
        raise ImportDataError(f"no camera info on '{topics.camera_info}'", path=label)
    camera = first.cameras[topics.camera_info][0].model_copy(update={"max_range_m": max_range})
    sizes = first.image_sizes if topics.image is not None else first.depth_sizes
    wrong = {size: n for size, n in sizes.items() if size != (camera.width, camera.height)}
    if wrong:
        (w, h), n = max(wrong.items(), key=lambda item: item[1])
        source = topics.image if topics.image is not None else topics.depth
        raise ImportDataError(
            f"{n} images on '{source}' are {w}x{h}, but camera info '{topics.camera_info}' says "
            f"{camera.width}x{camera.height}: give the camera info of these images "
            "(--camera-info-topic)",
            path=label,
        )
    return camera


def import_bag(
    bags: SequenceType[str | Path],
    map_yaml: str | Path | None,
    out: str | Path,
    topics: BagTopics = _DEFAULT_TOPICS,
    options: BagImportOptions = _DEFAULT_OPTIONS,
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
    label = bag_label(paths)
    _check_options(options, label)
    target = open_target(Path(out), map_yaml, label)
    kind, kind_reason = choose_kind(options, target)
    stem = paths[0].name.removesuffix(".bag").removesuffix(".mcap").removesuffix(".db3")
    sequence = options.sequence or stem.replace("/", "_") or "bag"
    replacing = check_clash(target, sequence, options.replace, label)

    reader = open_reader(paths, label)
    staging = target.root / "sequences" / f".{sequence}.importing"
    created = not target.root.exists()
    try:
        topics, detected = resolve_topics(reader, topics, label)
        first = read_first_pass(reader, topics, options, label)
        camera = _camera(first, topics, options, target, label)
        clock = clock_notes(first, options)
        for note in clock:
            log.warning("%s: %s", label, note)
        mounts = extrinsics_from_tf(first, topics)
        depth_scan = topics.depth is not None and (
            options.scan_from_depth or (topics.scan is None and topics.pointcloud is None)
        )
        plan = synchronize(first, topics, options, mounts.base, label, depth_scan)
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
        _clean_up(staging, target.root if created else None)
        raise
    reader.close()
    try:
        gt = _ground_truth(first, topics, options, gt_tum, plan.t[plan.selected], label)
        gt_source, without_gt = None, 0
        if gt is not None:
            gt_poses, gt_ok, gt_source = gt
            without_gt = int((~gt_ok).sum())
            for i, frame in enumerate(frames):
                if gt_ok[i]:
                    frame["gt"] = [float(v) for v in gt_poses[i]]
        extrinsics = None
        if mounts.laser is not None or mounts.camera is not None:
            extrinsics = Extrinsics(base_frame=mounts.base, laser=mounts.laser, camera=mounts.camera)
        source = {
            "bags": [p.name for p in paths],
            "topics": topics.used(),
            "sync_tolerance_s": plan.tolerances,
            "every": options.every,
            "time_offsets": dict(options.time_offsets),
            "scan_from_depth": depth_scan,
        }
        info = dataset_info(target, sequence, kind, camera, extrinsics, options, source, label)
        write_frames(staging / "frames.jsonl", frames)
        if target.existing is None:
            save_map(target.occupancy, target.root / "map.yaml")
        final = target.root / "sequences" / sequence
        old = target.root / "sequences" / f".{sequence}.replaced"
        if old.exists():
            shutil.rmtree(old)
        if final.exists():
            final.replace(old)
        try:
            staging.replace(final)
            write_dataset_info(target.root, info)
        except BaseException:
            if old.exists():  # put the replaced sequence back
                shutil.rmtree(final, ignore_errors=True)
                old.replace(final)
            raise
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        _clean_up(staging, target.root if created and not (target.root / DATASET_FILE).exists() else None)
        raise
    dataset = Dataset.open(target.root)
    if plan.dropped:
        log.warning("%s: dropped %s", label, ", ".join(f"{n} {r}" for r, n in plan.dropped.most_common()))
    t_sel = plan.t[plan.selected]
    action = "created" if target.existing is None else ("sequence replaced" if replacing else "appended to")
    return BagImportSummary(
        dataset=dataset,
        sequence=sequence,
        kind=kind,
        kind_reason=kind_reason,
        bags=paths,
        topics=topics.used(),
        detected=detected,
        reference=plan.reference,
        candidates=len(plan.t),
        written=len(frames),
        dropped=plan.dropped,
        gaps=gaps,
        camera=camera,
        duration_s=float(t_sel[-1] - t_sel[0]),
        tolerances=plan.tolerances,
        rates_hz=plan.rates_hz,
        clock=clock,
        extrinsics=mounts.notes,
        action=action,
        gt_source=gt_source,
        without_gt=without_gt,
    )


def _clean_up(staging: Path, created_root: Path | None) -> None:
    """Remove a failed import's staging folder, and the dataset folder when this import created it."""
    shutil.rmtree(staging, ignore_errors=True)
    if created_root is not None:
        shutil.rmtree(created_root, ignore_errors=True)


def _gap_notes(first: FirstPass, max_gap_s: float, label: Path) -> list[str]:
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


def _frames(
    reader: Any,
    first: FirstPass,
    topics: BagTopics,
    plan: Plan,
    mounts: Mounts,
    camera: CameraModel,
    depth_scan: bool,
    options: BagImportOptions,
    folder: Path,
    label: Path,
) -> list[dict[str, Any]]:
    """The frame dicts of the plan, with the chosen images and depth images written into ``folder``."""
    laser = mounts.laser.planar() if mounts.laser is not None else (0.0, 0.0, 0.0)
    depth_stream = first.streams.get("depth")
    image_files: dict[int, str] = {}
    depth_files: dict[int, str] = {}
    depth_scans: dict[int, tuple[dict[str, Any], tuple[float, float, float]]] = {}
    if topics.image is not None:
        chosen = {int(plan.order[k]): f"{i:06d}" for i, k in enumerate(plan.selected)}
        image_files = _write_pixels(reader, topics.image, "image", chosen, folder / "images", label)
    if depth_stream is not None and topics.depth is not None:
        chosen = {plan.depth_ordinal(k): f"{i:06d}" for i, k in enumerate(plan.selected)}
        info = first.cameras[first.depth_info][0] if first.depth_info in first.cameras else camera
        optical = mounts.depth_optical or Transform(rotation=OPTICAL_IN_BODY)

        def on_depth(ordinal: int, depth: NDArray[np.float32]) -> None:
            if not depth_scan:
                return
            if depth.shape != (info.height, info.width):
                raise ValueError(
                    f"depth image is {depth.shape[1]}x{depth.shape[0]}, but its camera info says "
                    f"{info.width}x{info.height}"
                )
            fx, fy, cx, cy = (float(v) for v in info.intrinsics())
            depth_scans[ordinal] = depth_to_scan(
                depth, fx, fy, cx, cy, optical.rotation, optical.translation, options.depth_slice
            )

        depth_files = _write_pixels(reader, topics.depth, "depth", chosen, folder / "depth", label, on_depth)
    scan_stream = first.streams.get("scan") or first.streams.get("pointcloud")
    frames: list[dict[str, Any]] = []
    for k in plan.selected:
        frame: dict[str, Any] = {"t": float(plan.t[k]), "odom": [float(v) for v in plan.odom[k]]}
        if depth_scan and depth_stream is not None:
            scan, camera_mount = depth_scans[plan.depth_ordinal(k)]
            motion = plan.depth_motion_at(k)
            frame["scan"] = _with_mount(scan, se2_compose(motion, camera_mount))
        elif scan_stream is not None and scan_stream.items:
            ordinal, motion = plan.scan_match(k)
            scan = scan_stream.items[ordinal]
            scan = flip_scan(scan) if mounts.laser_flipped else scan
            frame["scan"] = _with_mount(scan, se2_compose(motion, laser))
        if topics.image is not None:
            frame["image"] = image_files[int(plan.order[k])]
        if depth_stream is not None:
            frame["depth"] = depth_files[plan.depth_ordinal(k)]
        frames.append(frame)
    return frames
