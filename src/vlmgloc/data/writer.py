"""Write datasets in the contract (``docs/dataset-format.md``): ``frames.jsonl`` files, ``dataset.yaml``,
and :class:`DatasetWriter`, which makes a whole dataset folder (map, sequences, then ``dataset.yaml``).

Every file is written atomically (temporary file + rename), so an interrupted write never leaves a
half-written dataset behind.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from vlmgloc.data.contract import CameraModel, DatasetInfo, Frame, SequenceEvent
from vlmgloc.data.dataset import DATASET_FILE, FRAMES_FILE, SEQUENCE_KINDS, Dataset
from vlmgloc.errors import DatasetError
from vlmgloc.jsonio import dumps_json
from vlmgloc.maps import OccupancyMap, save_map

__all__ = ["DatasetWriter", "write_frames", "write_dataset_info"]


def write_frames(path: str | Path, frames: Iterable[Frame | dict[str, Any]]) -> int:
    """Write ``frames.jsonl`` atomically (temp file + rename, mode and owner kept, through a symbolic link);
    NaN/inf become ``null``. Returns the count."""
    from vlmgloc.jsonio import atomic_file

    count = 0
    with atomic_file(path, "w", encoding="utf-8") as handle:
        for frame in frames:
            data = frame.to_json_dict() if isinstance(frame, Frame) else frame
            handle.write(dumps_json(data, ensure_ascii=True))
            handle.write("\n")
            count += 1
    return count


class DatasetWriter:
    """Create a dataset folder: the map, sequences, then ``dataset.yaml`` listing them."""

    def __init__(
        self,
        root: str | Path,
        name: str,
        domain: str,
        camera: CameraModel | dict[str, Any],
        occupancy_map: OccupancyMap,
        extra: dict[str, Any] | None = None,
    ):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.domain = domain
        self.camera = camera if isinstance(camera, CameraModel) else CameraModel.model_validate(camera)
        self.extra = dict(extra or {})
        self.mapping: list[str] = []
        self.test: list[str] = []
        self.update: list[str] = []
        self.events: dict[str, list[SequenceEvent]] = {}
        save_map(occupancy_map, self.root / "map.yaml")

    def write_sequence(
        self,
        name: str,
        frames: Iterable[Frame | dict[str, Any]],
        kind: str = "test",
        events: Iterable[SequenceEvent | dict[str, Any]] = (),
    ) -> Path:
        """Write ``sequences/NAME/frames.jsonl`` and register it as a ``mapping``, ``test`` or ``update``
        sequence (with its ``events``, e.g. ``[{"t": 75.0, "kind": "kidnap"}]``, listed in ``dataset.yaml``)."""
        if kind not in SEQUENCE_KINDS:
            raise DatasetError(f"sequence kind must be one of {', '.join(SEQUENCE_KINDS)}, got '{kind}'")
        path = self.root / "sequences" / name / FRAMES_FILE
        write_frames(path, frames)
        checked = [e if isinstance(e, SequenceEvent) else SequenceEvent.model_validate(e) for e in events]
        if checked:
            self.events[name] = checked
        else:
            self.events.pop(name, None)
        target = {"mapping": self.mapping, "test": self.test, "update": self.update}[kind]
        if name not in target:
            target.append(name)
        return path

    def close(self) -> Dataset:
        """Write ``dataset.yaml`` and return the opened dataset."""
        info = DatasetInfo(
            name=self.name,
            domain=self.domain,
            camera=self.camera,
            sequences={"mapping": self.mapping, "test": self.test, "update": self.update},
            map="map.yaml",
            events=self.events,
            **self.extra,
        )
        write_dataset_info(self.root, info)
        return Dataset.open(self.root)


def write_dataset_info(root: str | Path, info: DatasetInfo) -> Path:
    """Write ``root/dataset.yaml`` atomically (temp file + rename); optional blocks that are unset are left out."""
    data = info.model_dump(mode="json")
    if not data["sequences"].get("update"):
        data["sequences"].pop("update", None)
    if data.get("extrinsics") is None:
        data.pop("extrinsics", None)
    if not data.get("events"):
        data.pop("events", None)
    if data.get("source") is None:
        data.pop("source", None)
    path = Path(root) / DATASET_FILE
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)
    return path
