"""The choices of a bag import (:class:`BagImportOptions`) and the ``--time-offset`` parser."""

from __future__ import annotations

import math
from collections.abc import Mapping
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass, field

from vlmgloc.data.depth_scan import DepthSlice
from vlmgloc.data.rosbag.decode import CloudSlice
from vlmgloc.errors import ImportDataError

__all__ = ["BagImportOptions", "parse_time_offsets"]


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
        allow_partial: import what can be read of a damaged bag (more than 1 % of its messages lost is
            an error otherwise).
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
    allow_partial: bool = False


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
