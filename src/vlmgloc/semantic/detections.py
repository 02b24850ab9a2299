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
from collections.abc import Callable, Iterable, Sequence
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

__all__ = ["Detections", "detections_from_frames", "camera_mount_of", "detections_from_dataset"]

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

    def __post_init__(self) -> None:
        n = len(self.texts)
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
    from vlmgloc.perception.annotations import Annotation, GroceryAnnotation, LabAnnotation
    from vlmgloc.perception.filtering import filter_annotation
    from vlmgloc.perception.parsing import annotation_from_dict
    from vlmgloc.perception.scene import range_of_depth, scene_items

    skipped = Counter() if skipped is None else skipped
    pose_rows: list[tuple[float, float, float]] = []
    bearings: list[float] = []
    ranges: list[float] = []
    texts: list[str] = []
    perms: list[str | None] = []
    classes: list[str | None] = []
    frame_ids: list[int] = []
    passes: list[int] = []
    spans: list[float] = []
    max_range = float(camera.max_range_m if max_range_m is None else max_range_m)
    for number, frame in enumerate(frames, start=first_frame):
        answers = [frame.annotation] + list(frame.extra_annotations or [])
        if all(a is None for a in answers):
            continue
        if frame.gt is None:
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
                pose_rows.append(frame.gt)
                bearings.append(item.bearing)
                ranges.append(float(distance))
                texts.append(item.text)
                perms.append(item.perm)
                classes.append(item.cls)
                frame_ids.append(number)
                passes.append(pass_number)
                left, right = camera.bearing_of_pixel(np.array([member.box[1], member.box[3]]) / 1000.0 * camera.width)
                spans.append(abs(float(left - right)))
    poses = np.asarray(pose_rows, dtype=np.float64).reshape(-1, 3)
    if camera_mount is not None:
        poses = se2_compose(poses, np.asarray(camera_mount, dtype=np.float64))
    direction = poses[:, 2] + np.asarray(bearings, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    xy = poses[:, :2] + r[:, None] * np.column_stack([np.cos(direction), np.sin(direction)])
    widths = r * np.asarray(spans, dtype=np.float64)
    return Detections(
        xy,
        texts,
        perms,
        classes,
        np.asarray(frame_ids, dtype=np.int64),
        np.asarray(passes, dtype=np.int64),
        domain,
        skipped,
        widths,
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
