"""The dataset side of a bag import: open or create the target, check that a new sequence fits it, and
the ``dataset.yaml`` it leads to (sequences appended, camera / map / mounts / domain checked for agreement)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlmgloc.data.contract import CameraModel, DatasetInfo, Extrinsics, SensorMount
from vlmgloc.data.dataset import DATASET_FILE, Dataset
from vlmgloc.data.rosbag.options import BagImportOptions
from vlmgloc.errors import ImportDataError
from vlmgloc.maps import OccupancyMap, load_map

__all__ = ["Target", "open_target", "dataset_info", "choose_kind", "check_clash", "MOUNT_TOLERANCE"]

MOUNT_TOLERANCE = 1e-3
"""Two mounts (m, rad) or intrinsics (relative) closer than this are the same."""


@dataclass
class Target:
    """The dataset the sequence goes into: an existing one (appended to) or a new one."""

    root: Path
    existing: Dataset | None
    occupancy: OccupancyMap

    @property
    def has_mapping(self) -> bool:
        return self.existing is not None and bool(self.existing.mapping_names)


def open_target(out: Path, map_yaml: str | Path | None, label: Path) -> Target:
    existing = Dataset.open(out) if (out / DATASET_FILE).is_file() else None
    if existing is None:
        if map_yaml is None:
            raise ImportDataError(f"--map is required to create a new dataset in {out}", path=label)
        return Target(out, None, load_map(map_yaml))
    occupancy = existing.map
    if map_yaml is not None:
        given = load_map(map_yaml)
        if given.content_hash != occupancy.content_hash:
            raise ImportDataError(
                f"--map {map_yaml} differs from the dataset's {existing.map_path}; a dataset has one "
                "map (leave --map out to use it, or import into a new --out)",
                path=label,
            )
    return Target(out, existing, occupancy)


def _same_camera(a: CameraModel, b: CameraModel) -> bool:
    def values(c: CameraModel) -> list[float]:
        return [float(v if v is not None else math.nan) for v in (c.width, c.height, c.fx, c.fy, c.cx, c.cy)]

    return all(abs(x - y) <= MOUNT_TOLERANCE * max(1.0, abs(x)) for x, y in zip(values(a), values(b), strict=True))


def _same_mount(a: SensorMount | None, b: SensorMount | None) -> bool:
    if a is None or b is None:
        return a is b
    return all(abs(getattr(a, k) - getattr(b, k)) <= MOUNT_TOLERANCE for k in ("x", "y", "z", "yaw"))


def _describe_camera(c: CameraModel) -> str:
    return f"{c.width}x{c.height} fx {c.fx:.1f} fy {c.fy:.1f} cx {c.cx:.1f} cy {c.cy:.1f}"


def dataset_info(
    target: Target,
    sequence: str,
    kind: str,
    camera: CameraModel,
    extrinsics: Extrinsics | None,
    options: BagImportOptions,
    source: dict[str, Any],
    label: Path,
) -> DatasetInfo:
    """The new ``dataset.yaml``: the existing one with this sequence added (checked for agreement), or a fresh one."""
    if target.existing is None:
        data: dict[str, Any] = {
            "name": options.name or sequence,
            "domain": options.domain or "lab",
            "camera": camera.model_dump(mode="json"),
            "sequences": {"mapping": [], "test": []},
            "map": "map.yaml",
            "format_version": 1,
        }
        if extrinsics is not None:
            data["extrinsics"] = extrinsics.model_dump(mode="json", exclude_none=True)
    else:
        info = target.existing.info
        if options.domain is not None and options.domain != info.domain:
            raise ImportDataError(
                f"--domain {options.domain} differs from the dataset's domain {info.domain}", path=label
            )
        if not _same_camera(camera, info.camera):
            raise ImportDataError(
                f"this bag's camera ({_describe_camera(camera)}) differs from the dataset's "
                f"({_describe_camera(info.camera)}); a dataset has one camera: import it into "
                "another --out",
                path=label,
            )
        if abs(camera.max_range_m - info.camera.max_range_m) > MOUNT_TOLERANCE:
            raise ImportDataError(
                f"--max-range {camera.max_range_m:g} differs from the dataset's camera.max_range_m "
                f"{info.camera.max_range_m:g}",
                path=label,
            )
        old = info.extrinsics or Extrinsics()
        new = extrinsics or Extrinsics()
        for name in ("laser", "camera"):
            if (
                getattr(old, name) is not None
                and getattr(new, name) is not None
                and not _same_mount(getattr(old, name), getattr(new, name))
            ):
                raise ImportDataError(
                    f"this bag's {name} mount {getattr(new, name).planar()} differs from the "
                    f"dataset's {getattr(old, name).planar()} (extrinsics.{name}); import it into "
                    "another --out",
                    path=label,
                )
        data = info.model_dump(mode="json")
        merged = Extrinsics(
            base_frame=old.base_frame or new.base_frame, laser=old.laser or new.laser, camera=old.camera or new.camera
        )
        if merged.laser is not None or merged.camera is not None:
            data["extrinsics"] = merged.model_dump(mode="json", exclude_none=True)
        for listed in ("mapping", "test"):
            data["sequences"][listed] = [n for n in data["sequences"][listed] if n != sequence]
        (data.get("events") or {}).pop(sequence, None)  # a replaced recording's events no longer apply
    data["sequences"][kind].append(sequence)
    data["source"] = _with_sequence_source(
        data.get("source") if target.existing is not None else None, sequence, source
    )
    return DatasetInfo.model_validate(data)


def _with_sequence_source(previous: Any, sequence: str, source: dict[str, Any]) -> dict[str, Any]:
    """The dataset's provenance with this import under ``sequences.NAME``; what was there before is kept
    (a provenance string becomes ``description``, another tool's keys stay)."""
    if previous is None:
        merged: dict[str, Any] = {"format": "rosbag"}
    elif isinstance(previous, dict):
        merged = dict(previous)
    else:
        merged = {"description": str(previous)}
    sequences = merged.get("sequences")
    merged["sequences"] = {**(sequences if isinstance(sequences, dict) else {}), sequence: source}
    return merged


def choose_kind(options: BagImportOptions, target: Target) -> tuple[str, str]:
    if options.kind is not None:
        if options.kind not in ("mapping", "test"):
            raise ImportDataError(f"--kind must be mapping or test, got '{options.kind}'")
        return options.kind, "as asked"
    if target.has_mapping:
        return "test", "test: the dataset already has a mapping sequence"
    return "mapping", "mapping: the dataset had no mapping sequence yet"


def check_clash(target: Target, sequence: str, replace: bool, label: Path) -> bool:
    """True when ``sequence`` exists and will be replaced; an error when it exists without ``replace``."""
    exists = target.existing is not None and sequence in target.existing.mapping_names + target.existing.test_names
    folder_exists = (target.root / "sequences" / sequence).exists()
    if (exists or folder_exists) and not replace:
        raise ImportDataError(
            f"the dataset already has a sequence '{sequence}'; choose another --sequence, or pass "
            "--replace to overwrite it",
            path=label,
        )
    return exists or folder_exists
