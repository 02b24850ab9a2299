"""Detections: the trusted, boxed VLM items of the mapping run placed in the map frame.

A detection's bearing comes from its box centre (camera model) and its range from ``depth_m`` (or the
median valid depth in its box, :func:`box_depth`); with the frame's ``gt`` pose (and the camera's mount)
this gives a map-frame point. Fusing the detections of one object into a landmark is
:mod:`vlmgloc.semantic.landmarks`.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import PerceptionConfig
from vlmgloc.data.depth import box_depth, load_depth_image
from vlmgloc.errors import DatasetError, SemanticMapError
from vlmgloc.geometry import se2_compose

if TYPE_CHECKING:
    from pathlib import Path

    from vlmgloc.data import CameraModel, Dataset, Frame

__all__ = [
    "Detections",
    "Sightings",
    "sightings_from_frames",
    "detections_from_frames",
    "camera_mount_of",
    "detections_from_dataset",
]

log = logging.getLogger(__name__)


@dataclass
class Detections:
    """Detections of the mapping run placed in the map frame (one row each).

    Attributes:
        xy: (N, 2) map-frame positions.
        texts: item texts (as scene strings write them, without tag).
        perms: permanence codes ("S"/"QS") or None.
        classes: fixed class of each item, or None.
        frames: (N,) global frame number (sightings are counted in distinct frames).
        passes: (N,) 0 for the main annotation, k for ``extra_annotations[k-1]``.
        domain: "lab" or "grocery" (grocery labels are compared by product name only).
        skipped: reasons and counts of the detections that could not be placed.
        widths: (N,) horizontal width (m) of each detection's box at its range; empty (the default): unknown (0).
        viewpoints: (F, 3) camera poses of the frames the detections were sought in (an answer and a pose),
            where each landmark could have been sighted from; empty: unknown.
    """

    xy: NDArray[np.float64]
    texts: list[str]
    perms: list[str | None]
    classes: list[str | None]
    frames: NDArray[np.int64]
    passes: NDArray[np.int64]
    domain: str = "lab"
    skipped: Counter[str] = field(default_factory=Counter)
    widths: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0, dtype=np.float64))
    viewpoints: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float64))

    def __post_init__(self) -> None:
        n = len(self.texts)
        self.viewpoints = np.asarray(self.viewpoints, dtype=np.float64).reshape(-1, 3)
        self.widths = np.asarray(self.widths, dtype=np.float64).reshape(-1)
        if self.widths.size == 0:
            self.widths = np.zeros(n, dtype=np.float64)
        if self.widths.shape[0] != n:
            raise SemanticMapError(f"detections have {n} texts but {self.widths.shape[0]} widths")

    def __len__(self) -> int:
        return len(self.texts)

    def subset(self, keep: NDArray[np.bool_]) -> Detections:
        """The detections where ``keep`` is True (same domain and skip counts)."""
        index = np.flatnonzero(keep)
        return Detections(
            self.xy[index],
            [self.texts[i] for i in index],
            [self.perms[i] for i in index],
            [self.classes[i] for i in index],
            self.frames[index],
            self.passes[index],
            self.domain,
            self.skipped,
            self.widths[index],
            self.viewpoints,
        )

    @classmethod
    def concatenate(cls, parts: Sequence[Detections], domain: str, skipped: Counter[str] | None = None) -> Detections:
        """All detections of ``parts`` in order (none: an empty set of ``domain``)."""
        return cls(
            np.concatenate([p.xy for p in parts]) if parts else np.zeros((0, 2)),
            [t for p in parts for t in p.texts],
            [t for p in parts for t in p.perms],
            [c for p in parts for c in p.classes],
            np.concatenate([p.frames for p in parts]) if parts else np.zeros(0, dtype=np.int64),
            np.concatenate([p.passes for p in parts]) if parts else np.zeros(0, dtype=np.int64),
            domain,
            Counter() if skipped is None else skipped,
            np.concatenate([p.widths for p in parts]) if parts else np.zeros(0),
            np.concatenate([p.viewpoints for p in parts]) if parts else np.zeros((0, 3)),
        )


@dataclass
class Sightings:
    """The trusted, boxed, ranged VLM items of a run's frames in the camera frame, before any pose.

    Parsing the annotations is the per-frame work; placing the items is arithmetic on poses. Kept
    apart, a run's sightings are parsed once and placed with whatever poses are claimed for it
    (``update-map`` places an update run's with the localizer's poses).

    Attributes:
        t: (N,) time of every frame given.
        annotated: (N,) whether the frame has a main annotation (an empty answer too).
        answered: (N,) whether it has any answer (main or extra).
        frame: (K,) index into the frames of each sighting's frame.
        bearing: (K,) bearing from the camera axis (rad), ``range_m`` (K,) its range (m), ``span`` (K,)
            the box's angular width (rad).
        texts, perms, classes: each sighting's text (as scene strings write it), permanence code, class.
        passes: (K,) 0 for the main annotation, k for ``extra_annotations[k-1]``.
        skipped: reasons and counts of the items that could not be placed.
    """

    t: NDArray[np.float64]
    annotated: NDArray[np.bool_]
    answered: NDArray[np.bool_]
    frame: NDArray[np.int64]
    bearing: NDArray[np.float64]
    range_m: NDArray[np.float64]
    span: NDArray[np.float64]
    texts: list[str]
    perms: list[str | None]
    classes: list[str | None]
    passes: NDArray[np.int64]
    skipped: Counter[str] = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.texts)

    def placed(
        self,
        keep: NDArray[np.bool_],
        poses: NDArray[np.float64],
        numbers: NDArray[np.int64],
        domain: str,
        camera_mount: tuple[float, float, float] | None = None,
    ) -> Detections:
        """The sightings where ``keep`` is True placed in the map frame: ``poses`` (one robot pose per
        kept sighting), ``numbers`` (the frame number each kept sighting is counted under)."""
        index = np.flatnonzero(keep)
        return _placed(
            poses,
            self.bearing[index],
            self.range_m[index],
            self.span[index],
            [self.texts[i] for i in index],
            [self.perms[i] for i in index],
            [self.classes[i] for i in index],
            numbers,
            self.passes[index],
            domain,
            self.skipped,
            camera_mount,
        )


def sightings_from_frames(
    frames: Iterable[Frame],
    camera: CameraModel,
    domain: str,
    perception: PerceptionConfig,
    depth_path_of: Callable[[Frame], Path | None] | None = None,
    skipped: Counter[str] | None = None,
    max_range_m: float | None = None,
    need_pose: bool = False,
) -> Sightings:
    """Every trusted, boxed detection of ``frames`` in the camera frame (:class:`Sightings`).

    Detections farther than ``max_range_m`` are dropped (None: ``camera.max_range_m``); grocery frames the
    VLM flagged ``suitable_for_localization: false`` are skipped, as on the query side. With
    ``need_pose`` a frame without a ``gt`` pose is skipped (counted in ``skipped``) before it is parsed.
    Arguments as for :func:`detections_from_frames`.
    """
    from vlmgloc.perception.annotations import Annotation, GroceryAnnotation, LabAnnotation
    from vlmgloc.perception.filtering import filter_annotation
    from vlmgloc.perception.parsing import annotation_from_dict
    from vlmgloc.perception.scene import range_of_depth, scene_items

    skipped = Counter() if skipped is None else skipped
    times: list[float] = []
    annotated: list[bool] = []
    answered: list[bool] = []
    bearings: list[float] = []
    ranges: list[float] = []
    texts: list[str] = []
    perms: list[str | None] = []
    classes: list[str | None] = []
    frame_ids: list[int] = []
    passes: list[int] = []
    spans: list[float] = []
    max_range = float(camera.max_range_m if max_range_m is None else max_range_m)
    for number, frame in enumerate(frames):
        times.append(frame.t)
        annotated.append(frame.annotation is not None)
        answers = [frame.annotation] + list(frame.extra_annotations or [])
        answered.append(any(a is not None for a in answers))
        if not answered[-1]:
            continue
        if need_pose and frame.gt is None:
            skipped["frame without gt pose"] += 1
            continue
        depth_image = None
        depth_loaded = False
        for pass_number, data in enumerate(answers):
            if data is None:
                continue
            parsed = annotation_from_dict(data, domain, max_items=perception.max_objects_per_answer)
            if isinstance(parsed, GroceryAnnotation) and parsed.suitable_for_localization is False:
                skipped["frame flagged unsuitable for localization"] += 1
                continue
            annotation = filter_annotation(parsed, perception)
            singles: list[Annotation] = (
                [LabAnnotation((o,)) for o in annotation.objects]
                if isinstance(annotation, LabAnnotation)
                else [GroceryAnnotation((p,)) for p in annotation.products]
            )
            for single in singles:
                member = single.objects[0] if isinstance(single, LabAnnotation) else single.products[0]
                if member.box is None:
                    skipped["no box"] += 1
                    continue
                items = scene_items(single, perception, camera)
                if not items:
                    skipped["empty label"] += 1
                    continue
                item = items[0]
                distance = item.depth
                if distance is None and depth_path_of is not None:
                    if not depth_loaded:
                        depth_loaded = True
                        path = depth_path_of(frame)
                        if path is not None:
                            try:
                                depth_image = load_depth_image(path)
                            except DatasetError as error:
                                log.warning("%s; its detections have no range", error)
                    if depth_image is not None:
                        distance = range_of_depth(box_depth(depth_image, member.box), item.bearing)
                if distance is None or not math.isfinite(distance) or distance <= 0.0:
                    skipped["no range"] += 1
                    continue
                if distance > max_range:
                    skipped["beyond the visibility range"] += 1
                    continue
                if item.bearing is None:
                    skipped["no bearing"] += 1
                    continue
                bearings.append(item.bearing)
                ranges.append(float(distance))
                texts.append(item.text)
                perms.append(item.perm)
                classes.append(item.cls)
                frame_ids.append(number)
                passes.append(pass_number)
                left, right = camera.bearing_of_pixel(np.array([member.box[1], member.box[3]]) / 1000.0 * camera.width)
                spans.append(abs(float(left - right)))
    return Sightings(
        np.asarray(times, dtype=np.float64),
        np.asarray(annotated, dtype=bool),
        np.asarray(answered, dtype=bool),
        np.asarray(frame_ids, dtype=np.int64),
        np.asarray(bearings, dtype=np.float64),
        np.asarray(ranges, dtype=np.float64),
        np.asarray(spans, dtype=np.float64),
        texts,
        perms,
        classes,
        np.asarray(passes, dtype=np.int64),
        skipped,
    )


def _placed(
    robot_poses: NDArray[np.float64],
    bearings: NDArray[np.float64],
    ranges: NDArray[np.float64],
    spans: NDArray[np.float64],
    texts: list[str],
    perms: list[str | None],
    classes: list[str | None],
    numbers: NDArray[np.int64],
    passes: NDArray[np.int64],
    domain: str,
    skipped: Counter[str],
    camera_mount: tuple[float, float, float] | None,
    viewpoints: NDArray[np.float64] | None = None,
) -> Detections:
    """Camera-frame items seen from ``robot_poses`` (one row each) as map-frame detections."""
    poses = np.asarray(robot_poses, dtype=np.float64).reshape(-1, 3)
    if camera_mount is not None:
        poses = se2_compose(poses, np.asarray(camera_mount, dtype=np.float64))
    direction = poses[:, 2] + bearings
    xy = poses[:, :2] + ranges[:, None] * np.column_stack([np.cos(direction), np.sin(direction)])
    return Detections(
        xy,
        texts,
        perms,
        classes,
        np.asarray(numbers, dtype=np.int64),
        passes,
        domain,
        skipped,
        ranges * spans,
        viewpoints=np.zeros((0, 3)) if viewpoints is None else viewpoints,
    )


def detections_from_frames(
    frames: Iterable[Frame],
    camera: CameraModel,
    domain: str,
    perception: PerceptionConfig,
    depth_path_of: Callable[[Frame], Path | None] | None = None,
    first_frame: int = 0,
    skipped: Counter[str] | None = None,
    camera_mount: tuple[float, float, float] | None = None,
    max_range_m: float | None = None,
) -> Detections:
    """Place every trusted, boxed detection of frames with a ``gt`` pose in the map frame.

    Detections farther than ``max_range_m`` are dropped (None: ``camera.max_range_m``; the semantic map
    builder passes its visibility range, so what is mapped is what the map's raycast can see). Grocery
    frames the VLM flagged ``suitable_for_localization: false`` are skipped, as on the query side.
    The result's ``viewpoints`` are the camera poses of the frames with an answer and a ``gt`` pose.

    Args:
        frames: :class:`vlmgloc.data.Frame` objects (time order).
        camera: the dataset's :class:`vlmgloc.data.CameraModel`.
        domain: "lab" or "grocery" (the annotation schema).
        perception: the trust filters and scene-text options (shared with queries).
        depth_path_of: ``frame -> Path | None`` of its depth image (for items without ``depth_m``).
        first_frame: number given to the first frame (to keep numbers unique across sequences).
        skipped: counter the reasons for unplaceable detections are added to.
        camera_mount: the camera's ``(x, y, yaw)`` in the robot frame (``extrinsics.camera``; None: at the
            robot's origin, looking forward); bearings and ranges are measured from it.
    """
    gt_rows: list[tuple[float, float, float]] = []

    def recording(stream: Iterable[Frame]) -> Iterator[Frame]:
        for frame in stream:
            gt_rows.append(frame.gt if frame.gt is not None else (math.nan, math.nan, math.nan))
            yield frame

    sightings = sightings_from_frames(
        recording(frames), camera, domain, perception, depth_path_of, skipped, max_range_m, need_pose=True
    )
    gt = np.asarray(gt_rows, dtype=np.float64).reshape(-1, 3)
    views = gt[sightings.answered & np.all(np.isfinite(gt), axis=1)]
    viewpoints = views if camera_mount is None else se2_compose(views, np.asarray(camera_mount, dtype=np.float64))
    return _placed(
        gt[sightings.frame],
        sightings.bearing,
        sightings.range_m,
        sightings.span,
        sightings.texts,
        sightings.perms,
        sightings.classes,
        sightings.frame + first_frame,
        sightings.passes,
        domain,
        sightings.skipped,
        camera_mount,
        viewpoints,
    )


def camera_mount_of(dataset: Dataset) -> tuple[float, float, float] | None:
    """The dataset's ``extrinsics.camera`` as ``(x, y, yaw)``, or None when it has none."""
    extrinsics = getattr(dataset.info, "extrinsics", None)
    return None if extrinsics is None or extrinsics.camera is None else extrinsics.camera.planar()


class _Counted:
    """An iterator that counts what it has handed out."""

    def __init__(self, items: Iterable[Frame]):
        self._items = iter(items)
        self.count = 0

    def __iter__(self) -> _Counted:
        return self

    def __next__(self) -> Frame:
        item = next(self._items)
        self.count += 1
        return item


def detections_from_dataset(
    dataset: Dataset, perception: PerceptionConfig, progress: bool = False, max_range_m: float | None = None
) -> Detections:
    """:func:`detections_from_frames` over all mapping sequences of a :class:`vlmgloc.data.Dataset`."""
    sequences = dataset.mapping_sequences()
    if not sequences:
        raise SemanticMapError("the dataset has no mapping sequence to build landmarks from", path=dataset.root)
    parts: list[Detections] = []
    skipped: Counter[str] = Counter()
    offset = 0
    for sequence in sequences:
        frames = _Counted(sequence.frames())  # streamed: a large store's frames do not fit in memory
        iterator: Iterable[Frame] = frames
        if progress:
            from rich.progress import track

            iterator = track(frames, description=f"detections {sequence.name}", transient=True)
        parts.append(
            detections_from_frames(
                iterator,
                dataset.camera,
                dataset.domain,
                perception,
                depth_path_of=sequence.depth_path,
                first_frame=offset,
                skipped=skipped,
                camera_mount=camera_mount_of(dataset),
                max_range_m=max_range_m,
            )
        )
        offset += frames.count
    merged = Detections.concatenate(parts, dataset.domain, skipped)
    if skipped:
        log.info("detections not placed: %s", ", ".join(f"{k}: {v}" for k, v in sorted(skipped.items())))
    return merged
