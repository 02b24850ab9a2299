"""Validate a whole dataset (``vlmgloc validate``): every problem listed with file and line, and a
summary of each sequence (frames, scans, annotations, ground truth, images)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from vlmgloc.data.dataset import DATASET_FILE, FRAMES_FILE, Dataset, Problem, Sequence
from vlmgloc.errors import DatasetError, MapError

__all__ = ["SequenceSummary", "ValidationReport", "validate_dataset", "mapping_without_gt_warning"]


@dataclass
class SequenceSummary:
    name: str
    kind: str
    frames: int = 0
    skipped: int = 0
    scan_beams: int | None = None
    scans: int = 0
    annotated: int = 0
    with_gt: int = 0
    images: int = 0
    t_start: float | None = None
    t_end: float | None = None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.t_start is None or self.t_end is None else self.t_end - self.t_start


@dataclass
class ValidationReport:
    root: Path
    name: str | None = None
    domain: str | None = None
    map_size: tuple[int, int] | None = None
    resolution: float | None = None
    sequences: list[SequenceSummary] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    """Valid but unusable for some step (a mapping run without ground truth cannot be mapped)."""

    @property
    def ok(self) -> bool:
        return not self.problems


def mapping_without_gt_warning(sequence: str) -> str:
    """What to say about a mapping sequence none of whose frames has a ground-truth pose."""
    return (
        f"mapping sequence '{sequence}' has no ground-truth pose: build-map places landmarks from the "
        "ground-truth poses of mapping frames, so it will find no landmark there; import it again with "
        "--gt poses.tum, --gt-topic TOPIC or --gt-frames map:base_link (or as --kind test)"
    )


def validate_dataset(root: str | Path, check_files: bool = True, max_problems: int = 1000) -> ValidationReport:
    """Check a whole dataset and summarise it; every problem is listed with file and line."""
    root = Path(root)
    report = ValidationReport(root=root)
    try:
        dataset = Dataset.open(root)
    except DatasetError as error:
        report.problems.append(Problem(error.path or root, error.line, error.message))
        return report
    report.name, report.domain = dataset.name, dataset.domain
    try:
        occupancy = dataset.map
        report.map_size = (occupancy.width, occupancy.height)
        report.resolution = occupancy.resolution
    except MapError as error:
        report.problems.append(Problem(error.path or dataset.map_path, error.line, error.message))
    seen: set[str] = set()
    for kind, names in (
        ("mapping", dataset.mapping_names),
        ("test", dataset.test_names),
        ("update", dataset.update_names),
    ):
        for name in names:
            if name in seen:
                report.problems.append(Problem(root / DATASET_FILE, None, f"sequence '{name}' is listed twice"))
                continue
            seen.add(name)
            seq = Sequence(dataset, name)
            summary = SequenceSummary(name=name, kind=kind)
            report.sequences.append(summary)
            if not seq.frames_path.is_file():
                report.problems.append(Problem(seq.frames_path, None, f"sequence '{name}' has no {FRAMES_FILE}"))
                continue
            for number, frame, problem in seq.iter_checked():
                if frame is None:
                    summary.skipped += 1
                    if len(report.problems) < max_problems:
                        report.problems.append(Problem(seq.frames_path, number, problem or "bad frame"))
                    continue
                summary.frames += 1
                summary.t_start = frame.t if summary.t_start is None else summary.t_start
                summary.t_end = frame.t
                if frame.scan is not None:
                    summary.scans += 1
                    summary.scan_beams = len(frame.scan.ranges)
                if frame.annotation is not None:
                    summary.annotated += 1
                if frame.gt is not None:
                    summary.with_gt += 1
                if frame.image is not None:
                    summary.images += 1
                    if check_files and not (seq.folder / frame.image).is_file():
                        report.problems.append(Problem(seq.frames_path, number, f"image '{frame.image}' not found"))
                if frame.depth is not None and check_files and not (seq.folder / frame.depth).is_file():
                    report.problems.append(Problem(seq.frames_path, number, f"depth '{frame.depth}' not found"))
            if summary.frames == 0:
                report.problems.append(Problem(seq.frames_path, None, "sequence has no valid frames"))
            elif kind == "mapping" and summary.with_gt == 0:
                report.warnings.append(mapping_without_gt_warning(name))
    return report
