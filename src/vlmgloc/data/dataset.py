"""Read and stream datasets in the contract (``docs/dataset-format.md``).

Policy for bad frames (the same everywhere): ``Sequence.frames()`` skips a frame that cannot be
trusted (malformed JSON, missing/NaN pose, a scan with the wrong number of ranges, a path that
leaves the dataset folder, a timestamp not after the previous one) and logs a warning naming
``file:line``; ``validate_dataset`` (:mod:`vlmgloc.data.validation`) reports every such problem and
fails. A broken ``dataset.yaml`` or map is always an error. Writing a dataset is
:mod:`vlmgloc.data.writer`.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from vlmgloc.data.contract import KNOWN_FRAME_KEYS, CameraModel, DatasetInfo, Frame, SequenceEvent
from vlmgloc.errors import DatasetError, MapError
from vlmgloc.files import read_mapping
from vlmgloc.maps import OccupancyMap, load_map

__all__ = ["Dataset", "Sequence", "Problem"]

log = logging.getLogger(__name__)

DATASET_FILE = "dataset.yaml"
FRAMES_FILE = "frames.jsonl"
SEQUENCE_KINDS = ("mapping", "test", "update")


@dataclass(frozen=True)
class Problem:
    """One thing wrong in a dataset, at ``path:line``."""

    path: Path
    line: int | None
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}" if self.line is not None else f"{self.path}: {self.message}"


MAX_NESTING = 64
"""Deepest nesting of lists/objects a frame may hold (deeper: the frame is skipped with a reason)."""
MAX_FRAME_LINE_CHARS = 4 * 1024 * 1024
"""A ``frames.jsonl`` line longer than this (4 Mi characters; a frame with a scan and a full answer is a
few KB) is skipped with its length, never read whole: a runaway answer cannot fill memory."""


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")


def _text_nesting(text: str) -> int:
    """Deepest nesting of arrays/objects in valid JSON ``text`` (brackets inside strings ignored).

    This is the nesting of the decoded value, so a frame whose text is within the limit needs no walk
    over its decoded items: the walk of every frame took 14 % of a grocery map build (measured).
    """
    depth = deepest = 0
    for char in _NOT_BRACKET.sub("", _JSON_STRING.sub("", text)):
        if char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def _nesting_exceeds(value: Any, limit: int) -> bool:
    """Whether ``value`` nests lists/dicts more than ``limit`` levels deep (iterative: no recursion)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children: Iterable[Any]
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list):
            children = item
        else:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list)))
    return False


def _pydantic_message(error: ValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"])
        msg = item["msg"].removeprefix("Value error, ")
        parts.append(f"{where}: {msg}" if where else msg)
    return "; ".join(parts)


class Sequence:
    """One recorded sequence: ``sequences/NAME/frames.jsonl``, streamed lazily in time order."""

    def __init__(self, dataset: Dataset, name: str):
        self.dataset = dataset
        self.name = name
        self.folder = dataset.root / "sequences" / name
        self.frames_path = self.folder / FRAMES_FILE

    def __repr__(self) -> str:
        return f"Sequence({self.name!r}, {self.frames_path})"

    @property
    def events(self) -> list[SequenceEvent]:
        """This sequence's events from ``dataset.yaml`` (empty when it lists none), in time order."""
        return sorted(self.dataset.info.events.get(self.name, []), key=lambda e: e.t)

    def event_times(self, kind: str) -> list[float]:
        """Times of this sequence's events of one ``kind`` (e.g. ``"kidnap"``)."""
        return [e.t for e in self.events if e.kind == kind]

    def _resolve(self, relative: str, line: int, key: str) -> Path:
        if os.path.isabs(relative):
            raise ValueError(f"{key} path '{relative}' must be relative to the sequence folder")
        resolved = (self.folder / relative).resolve()
        root = self.dataset.root.resolve()
        if root != resolved and root not in resolved.parents:
            raise ValueError(f"{key} path '{relative}' leaves the dataset folder")
        return resolved

    def iter_checked(self) -> Iterator[tuple[int, Frame | None, str | None]]:
        """Yield ``(line, frame, None)`` for good frames and ``(line, None, problem)`` for bad ones."""
        if not self.frames_path.is_file():
            raise DatasetError(f"sequence '{self.name}' has no {FRAMES_FILE}", path=self.frames_path)
        last_t: float | None = None
        n_ranges: int | None = None
        warned: set[str] = set()
        extrinsics = self.dataset.info.extrinsics
        laser = None if extrinsics is None or extrinsics.laser is None else extrinsics.laser.planar()
        with self.frames_path.open("r", encoding="utf-8", errors="replace") as handle:
            for number, raw, size in _bounded_lines(handle, MAX_FRAME_LINE_CHARS):
                if raw is None:
                    yield (
                        number,
                        None,
                        f"line is {size:,} characters long, more than the {MAX_FRAME_LINE_CHARS:,} a frame may have",
                    )
                    continue
                text = raw.strip()
                if not text:
                    continue
                try:
                    data = json.loads(text)
                except json.JSONDecodeError as error:
                    yield number, None, f"malformed JSON ({error.msg} at column {error.colno})"
                    continue
                except RecursionError:
                    yield number, None, f"nested more than {MAX_NESTING} levels deep"
                    continue
                if not isinstance(data, dict):
                    yield number, None, f"a frame must be a JSON object, got {type(data).__name__}"
                    continue
                if _text_nesting(text) > MAX_NESTING and _nesting_exceeds(
                    [v for k, v in data.items() if k != "scan"], MAX_NESTING
                ):
                    yield number, None, f"nested more than {MAX_NESTING} levels deep"
                    continue
                unknown = set(data) - KNOWN_FRAME_KEYS - warned
                if unknown:
                    warned |= unknown
                    log.warning(
                        "%s:%d: unknown frame key(s) %s kept but not used (reported once per sequence)",
                        self.frames_path,
                        number,
                        ", ".join(sorted(map(str, unknown))),
                    )
                try:
                    frame = Frame.model_validate(data)
                except ValidationError as error:
                    yield number, None, _pydantic_message(error)
                    continue
                try:
                    for key in ("image", "depth"):
                        value = getattr(frame, key)
                        if value is not None:
                            self._resolve(value, number, key)
                except ValueError as error:
                    yield number, None, str(error)
                    continue
                if frame.scan is not None:
                    if n_ranges is None:
                        n_ranges = len(frame.scan.ranges)
                    elif len(frame.scan.ranges) != n_ranges:
                        yield (
                            number,
                            None,
                            (f"scan has {len(frame.scan.ranges)} ranges but this sequence's scans have {n_ranges}"),
                        )
                        continue
                if last_t is not None and frame.t <= last_t:
                    kind = "duplicate" if frame.t == last_t else "out-of-order"
                    yield number, None, f"{kind} timestamp {frame.t} (previous frame: {last_t})"
                    continue
                last_t = frame.t
                if frame.scan is not None and frame.scan.mount is None and laser is not None:
                    frame.scan.mount = laser
                yield number, frame, None

    def frames(self, on_skip: Callable[[Problem], None] | None = None) -> Iterator[Frame]:
        """Stream the good frames in time order; each skipped frame is logged (and passed to ``on_skip``)."""
        for number, frame, problem in self.iter_checked():
            if frame is None:
                issue = Problem(self.frames_path, number, f"{problem}; frame skipped")
                log.warning("%s", issue)
                if on_skip is not None:
                    on_skip(issue)
                continue
            yield frame

    def load(self) -> list[Frame]:
        """All good frames in memory (fine for test trajectories; stream mapping runs instead)."""
        return list(self.frames())

    def image_path(self, frame: Frame) -> Path | None:
        return None if frame.image is None else self._resolve(frame.image, 0, "image")

    def depth_path(self, frame: Frame) -> Path | None:
        return None if frame.depth is None else self._resolve(frame.depth, 0, "depth")


class Dataset:
    """A dataset folder: ``dataset.yaml``, the occupancy map and ``sequences/NAME/frames.jsonl``."""

    def __init__(self, root: str | Path, info: DatasetInfo):
        self.root = Path(root)
        self.info = info

    @classmethod
    def open(cls, root: str | Path) -> Dataset:
        """Open and check ``root/dataset.yaml`` (the map and frames are read lazily)."""
        root = Path(root)
        if not root.exists():
            raise DatasetError("dataset folder not found", path=root)
        if root.is_file() and root.name == DATASET_FILE:
            root = root.parent
        path = root / DATASET_FILE
        if not path.is_file():
            raise DatasetError(f"not a dataset: no {DATASET_FILE} in this folder", path=root)
        data = read_mapping(path, DatasetError, what=DATASET_FILE)
        try:
            info = DatasetInfo.model_validate(data)
        except ValidationError as error:
            raise DatasetError(_pydantic_message(error), path=path) from None
        unknown = sorted(str(k) for k in (info.model_extra or {}))
        unknown += sorted(f"camera.{k}" for k in (info.camera.model_extra or {}))
        if unknown:
            log.warning(
                "%s: unknown key(s) %s kept but not used (a typo, or a newer format?)", path, ", ".join(unknown)
            )
        return cls(root, info)

    @property
    def name(self) -> str:
        return self.info.name

    @property
    def domain(self) -> str:
        return self.info.domain

    @property
    def camera(self) -> CameraModel:
        return self.info.camera

    @property
    def map_path(self) -> Path:
        return self.root / self.info.map

    @cached_property
    def map(self) -> OccupancyMap:
        return load_map(self.map_path)

    @property
    def mapping_names(self) -> list[str]:
        return list(self.info.sequences.mapping)

    @property
    def test_names(self) -> list[str]:
        return list(self.info.sequences.test)

    @property
    def update_names(self) -> list[str]:
        """The ``update`` runs: later runs without ground truth (``vlmgloc update-map``)."""
        return list(self.info.sequences.update)

    def sequence(self, name: str) -> Sequence:
        known = self.mapping_names + self.test_names + self.update_names
        if name not in known:
            raise DatasetError(
                f"no sequence '{name}' (this dataset has: {', '.join(known) or 'none'})", path=self.root / DATASET_FILE
            )
        return Sequence(self, name)

    def protected_paths(self) -> list[Path]:
        """The dataset's own files (``dataset.yaml``, the map YAML and image), resolved."""
        paths = [(self.root / DATASET_FILE).resolve(), self.map_path.resolve()]
        try:
            from vlmgloc.maps.io import load_map_metadata

            paths.append(Path(load_map_metadata(self.map_path)["image"]).resolve())
        except MapError:
            pass
        return paths

    def check_output(self, path: str | Path, folder: bool = False, option: str = "--out") -> Path:
        """Refuse an output path that would overwrite the recording; returns ``path``.

        Refused: ``dataset.yaml``, the map files, anything under ``sequences/`` (frames, images,
        depth) and the dataset folder itself; an existing folder where a file is written
        (``folder=False``) or an existing file where a folder is written (``folder=True``), and a path
        under a file (``run.tum/x``), which no folder can be made for.
        """
        path = Path(path)
        under_file = next((p for p in path.absolute().parents if p.exists() and not p.is_dir()), None)
        if under_file is not None:
            raise DatasetError(f"{option} is under {under_file}, which is a file, not a folder", path=path)
        resolved = path.resolve()
        root = self.root.resolve()
        sequences = root / "sequences"
        if (
            resolved == root
            or resolved in self.protected_paths()
            or sequences == resolved
            or sequences in resolved.parents
        ):
            raise DatasetError(
                f"{option} {path} would overwrite the dataset's own files; write outside "
                f"{DATASET_FILE}, the map and sequences/ (e.g. {self.root / 'runs'})",
                path=path,
            )
        if not folder and path.is_dir():
            raise DatasetError(f"{option} is a folder; give a file name (e.g. {path / 'estimate.tum'})", path=path)
        if folder and path.exists() and not path.is_dir():
            raise DatasetError(f"{option} is a file, but a folder is written here; give a folder name", path=path)
        return path

    def mapping_sequences(self) -> list[Sequence]:
        return [Sequence(self, n) for n in self.mapping_names]

    def test_sequences(self) -> list[Sequence]:
        return [Sequence(self, n) for n in self.test_names]

    def update_sequences(self) -> list[Sequence]:
        return [Sequence(self, n) for n in self.update_names]


def _bounded_lines(handle: Any, limit: int) -> Iterator[tuple[int, str | None, int]]:
    """``(number, line, length)`` of each line; a line longer than ``limit`` is ``(number, None, length)``,
    read in ``limit``-sized pieces that are not kept."""
    number = 0
    while True:
        line = handle.readline(limit + 1)
        if not line:
            return
        number += 1
        if len(line) <= limit or line.endswith("\n") and len(line) == limit + 1:
            yield number, line, len(line)
            continue
        size = len(line)
        while not line.endswith("\n"):
            line = handle.readline(limit)
            if not line:
                break
            size += len(line)
        yield number, None, size
