"""The annotate pipeline: every frame of a dataset's sequences through a VLM, answers into ``frames.jsonl``.

Per frame (lab): the whole image and the lab prompt. Per frame (grocery): the detector's boxes,
crop grids labelled C0, C1, ..., the grocery prompt with ``{n}``, and each product the VLM names
mapped back to its box. Both then: parse (``perception.annotations.parse_vlm_text`` repairs what it
safely can), re-ask once when nothing trustworthy came back, and fill ``depth_m`` from the depth
image (median of the valid pixels in the box) when the frame has one.

Every answer goes through the SQLite cache, so a run killed halfway resumes where it stopped
without a repeated request. A frame that fails is marked (``vlm.status = "failed"``, the raw text
kept) and never stops the run; only a back end that cannot work at all (rejected key, unknown
model) stops it. ``frames.jsonl`` is rewritten atomically once a sequence is done, the original
kept as ``frames.jsonl.bak`` until the new file is in place; lines this pipeline cannot read are
written back unchanged.
"""

from __future__ import annotations

import json
import logging
import shutil
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data import Dataset, Frame
from vlmgloc.data.dataset import Sequence
from vlmgloc.data.depth import load_depth_image
from vlmgloc.errors import DatasetError, VlmBackendError, VlmGlocError
from vlmgloc.perception.annotations import (
    GroceryAnnotation,
    GroceryProduct,
    ParseResult,
    annotation_to_dict,
    parse_vlm_text,
)
from vlmgloc.perception.detector import Detector
from vlmgloc.perception.grid import compose_grids, normalize_crop_id
from vlmgloc.perception.perceiver import ask_parsed, needs_reask
from vlmgloc.perception.perceiver import with_depth as _with_depth
from vlmgloc.perception.vlm.base import image_mime_type
from vlmgloc.perception.vlm.client import Answer, VlmClient
from vlmgloc.perception.vlm.prompts import load_prompt, render_prompt, response_schema
from vlmgloc.perception.vlm.replay import ReplayBackend

__all__ = [
    "AnnotateOptions",
    "FrameOutcome",
    "SequenceReport",
    "annotate_sequence",
    "annotate_dataset",
    "needs_reask",
    "rewrite_frames",
]

log = logging.getLogger(__name__)

_MAX_PROBLEMS_KEPT = 10


@dataclass
class AnnotateOptions:
    """Settings of one annotate run (the CLI's options).

    Attributes:
        prompt_path: a prompt file replacing the packaged one (None: Appendix I verbatim).
        structured: ask the server for JSON constrained by the answer's schema.
        reask: ask once more when nothing trustworthy could be parsed.
        max_concurrency: requests in flight at once.
        depth_scale_m: metres per unit of integer depth images (0.001: millimetres).
        tile_px / max_crops_per_grid / crop_pad: grocery grid layout (see ``perception.grid``).
    """

    prompt_path: str | Path | None = None
    structured: bool = True
    reask: bool = True
    max_concurrency: int = 4
    depth_scale_m: float = 0.001
    tile_px: int = 224
    max_crops_per_grid: int = 48
    crop_pad: float = 0.05


@dataclass
class FrameOutcome:
    """What the pipeline decided for one frame line."""

    line: int
    status: str
    annotation: dict[str, Any] | None = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class SequenceReport:
    """Counts for one annotated sequence."""

    name: str
    frames: int = 0
    ok: int = 0
    partial: int = 0
    failed: int = 0
    skipped: int = 0
    reasked: int = 0
    written: Path | None = None

    def count(self, outcome: FrameOutcome) -> None:
        self.frames += 1
        if outcome.status in ("ok", "partial", "failed", "skipped"):
            setattr(self, outcome.status, getattr(self, outcome.status) + 1)
        if outcome.info.get("reasked"):
            self.reasked += 1


def _sendable_image(path: Path) -> Any:
    """The image file's bytes as they are when a VLM reads the format (PNG, JPEG, WebP, ...), else decoded."""
    data = path.read_bytes()
    try:
        image_mime_type(data)
        return data
    except VlmBackendError:
        from PIL import Image

        with Image.open(path) as image:
            return image.convert("RGB")


def _summary(result: ParseResult) -> dict[str, Any]:
    info: dict[str, Any] = {"kept": result.kept, "dropped": result.dropped}
    if result.problems:
        info["problems"] = result.problems[:_MAX_PROBLEMS_KEPT]
    if result.repairs:
        info["repairs"] = list(result.repairs)
    if result.truncated:
        info["truncated"] = True
    return info


class _FrameAnnotator:
    """Turns one frame into a :class:`FrameOutcome` (thread-safe: no shared mutable state but the client)."""

    def __init__(self, sequence: Sequence, domain: str, client: VlmClient | None, replay: ReplayBackend | None,
                 detector: Detector | None, options: AnnotateOptions):
        self.sequence = sequence
        self.domain = domain
        self.client = client
        self.replay = replay
        self.detector = detector
        self.options = options
        self.template = load_prompt(domain, options.prompt_path)
        self.schema = response_schema(domain) if options.structured else None

    def _ask(self, images: list[Any], prompt: str) -> tuple[Answer, ParseResult | None, bool]:
        """Ask, parse, and re-ask once if nothing trustworthy came back; (answer, parse, re-asked)."""
        assert self.client is not None
        return ask_parsed(self.client, images, prompt, self.domain, self.schema, self.options.reask)

    def _depth(self, frame: Frame) -> NDArray[np.float64] | None:
        path = self.sequence.depth_path(frame)
        if path is None:
            return None
        try:
            return load_depth_image(path, self.options.depth_scale_m)
        except DatasetError as error:
            log.warning("%s; depth_m left as the answer gave it", error)
            return None

    def _meta(self, answer: Answer | None) -> dict[str, Any]:
        backend = self.replay if self.replay is not None else self.client.backend  # type: ignore[union-attr]
        info: dict[str, Any] = {"backend": backend.name, "model": backend.model}
        if answer is not None and answer.response is not None:
            info.update(cached=answer.cached, latency_s=round(answer.response.latency_s, 3),
                        finish_reason=answer.response.finish_reason)
        return info

    def __call__(self, line: int, frame: Frame) -> FrameOutcome:
        try:
            if self.replay is not None:
                return self._replayed(line, frame)
            if frame.image is None:
                return FrameOutcome(line, "skipped", info={"reason": "no image"})
            if self.domain == "lab":
                return self._lab(line, frame)
            return self._grocery(line, frame)
        except (VlmGlocError, OSError) as error:
            if getattr(error, "fatal", False):
                raise
            log.warning("%s:%d: frame failed: %s", self.sequence.frames_path, line, error)
            return FrameOutcome(line, "failed", info={"failure": type(error).__name__, "message": str(error)})

    def _replayed(self, line: int, frame: Frame) -> FrameOutcome:
        assert self.replay is not None
        response = self.replay.response_for(self.sequence.name, frame)
        if response is None:
            return FrameOutcome(line, "skipped", info={"reason": "no stored annotation to replay"})
        result = parse_vlm_text(response.text, self.domain)
        annotation = _with_depth(result.annotation, self._depth(frame))
        info = self._meta(None) | _summary(result)
        return FrameOutcome(line, "partial" if result.dropped else "ok", annotation_to_dict(annotation), info)

    def _failed(self, line: int, answer: Answer, result: ParseResult | None, reasked: bool) -> FrameOutcome:
        info = self._meta(answer) | {"failure": answer.failure or "unparsable", "raw_text": answer.text}
        if answer.message:
            info["message"] = answer.message
        if result is not None:
            info |= _summary(result)
        if reasked:
            info["reasked"] = True
        return FrameOutcome(line, "failed", None, info)

    def _lab(self, line: int, frame: Frame) -> FrameOutcome:
        path = self.sequence.image_path(frame)
        assert path is not None
        if not path.is_file():
            return FrameOutcome(line, "failed", info={"failure": "missing_image", "message": f"{path} not found"})
        prompt = render_prompt(self.template)
        answer, result, reasked = self._ask([_sendable_image(path)], prompt)
        if result is None or needs_reask(result):
            return self._failed(line, answer, result, reasked)
        annotation = _with_depth(result.annotation, self._depth(frame))
        info = self._meta(answer) | _summary(result) | ({"reasked": True} if reasked else {})
        return FrameOutcome(line, "partial" if result.dropped else "ok", annotation_to_dict(annotation), info)

    def _grocery(self, line: int, frame: Frame) -> FrameOutcome:
        from PIL import Image

        path = self.sequence.image_path(frame)
        assert path is not None
        if not path.is_file():
            return FrameOutcome(line, "failed", info={"failure": "missing_image", "message": f"{path} not found"})
        with Image.open(path) as opened:
            image = opened.convert("RGB")
        detections = self.detector.detect(image, key=f"{self.sequence.name}/{frame.image}")
        if not detections:
            empty = GroceryAnnotation((), suitable_for_localization=False)
            return FrameOutcome(line, "ok", annotation_to_dict(empty), self._meta(None) | {"crops": 0})
        grids = compose_grids(image, [d.box for d in detections], tile_px=self.options.tile_px,
                              max_per_grid=self.options.max_crops_per_grid, pad=self.options.crop_pad)
        products: list[GroceryProduct] = []
        suitable = False
        failures: list[Answer] = []
        last: Answer | None = None
        info: dict[str, Any] = {"crops": len(detections), "grids": len(grids), "kept": 0, "dropped": 0}
        problems: list[str] = []
        for grid in grids:
            answer, result, reasked = self._ask([grid.image], render_prompt(self.template, n=grid.n))
            last = answer
            if reasked:
                info["reasked"] = True
            if result is None or needs_reask(result):
                failures.append(answer)
                continue
            cells = grid.cells_by_id()
            info["dropped"] += result.dropped
            problems.extend(result.problems)
            assert isinstance(result.annotation, GroceryAnnotation)
            suitable = suitable or result.annotation.suitable_for_localization
            for product in result.annotation.products:
                cell = cells.get(normalize_crop_id(product.id))
                if cell is None:
                    info["dropped"] += 1
                    problems.append(f"product '{product.product_name}' has id {product.id!r}, not a crop of this grid")
                    continue
                products.append(replace(product, id=f"C{cell.index}", box=cell.box))
        info["kept"] = len(products)
        if problems:
            info["problems"] = problems[:_MAX_PROBLEMS_KEPT]
        if len(failures) == len(grids):
            return self._failed(line, failures[0], None, bool(info.get("reasked")))
        annotation = _with_depth(GroceryAnnotation(tuple(products), suitable_for_localization=suitable and bool(products)),
                                 self._depth(frame))
        info = self._meta(last) | info
        status = "partial" if failures or info["dropped"] else "ok"
        if failures:
            info["failed_grids"] = len(failures)
            info["failure"] = failures[0].failure
        return FrameOutcome(line, status, annotation_to_dict(annotation), info)


def rewrite_frames(path: Path, outcomes: dict[int, FrameOutcome]) -> Path:
    """Write ``outcomes`` into ``frames.jsonl`` atomically; the original stays as ``.bak`` until done.

    A skipped frame keeps whatever annotation it had; a failed one loses it (the run's answer is
    "none") and gets ``vlm.status = "failed"`` with the raw text; lines without an outcome (ones the
    dataset reader skips) are copied unchanged.
    """
    backup = path.with_name(path.name + ".bak")
    tmp = path.with_name(path.name + ".tmp")
    shutil.copy2(path, backup)
    with path.open("r", encoding="utf-8", errors="replace") as source, tmp.open("w", encoding="utf-8") as target:
        for number, raw in enumerate(source, start=1):
            outcome = outcomes.get(number)
            if outcome is None or outcome.status == "skipped":
                target.write(raw if raw.endswith("\n") else raw + "\n")
                continue
            data = json.loads(raw)
            if outcome.annotation is None:
                data.pop("annotation", None)
            else:
                data["annotation"] = outcome.annotation
            data["vlm"] = {"status": outcome.status} | outcome.info
            target.write(json.dumps(data, ensure_ascii=False, separators=(",", ":"), allow_nan=False))
            target.write("\n")
    tmp.replace(path)
    backup.unlink()
    return path


ProgressCallback = Callable[[FrameOutcome], None]


def annotate_sequence(dataset: Dataset, sequence_name: str, client: VlmClient | None = None,
                      replay: ReplayBackend | None = None, detector: Detector | None = None,
                      options: AnnotateOptions | None = None, on_frame: ProgressCallback | None = None,
                      write: bool = True) -> SequenceReport:
    """Annotate every readable frame of one sequence; ``frames.jsonl`` rewritten at the end if ``write``.

    Exactly one of ``client`` (a real back end behind the cache) and ``replay`` is given.
    """
    if (client is None) == (replay is None):
        raise VlmGlocError("annotate needs exactly one of a VLM client or a replay source")
    options = options or AnnotateOptions()
    if dataset.domain == "grocery" and replay is None and detector is None:
        raise VlmGlocError("grocery frames need a product detector (--detector-weights or --boxes-file)")
    sequence = dataset.sequence(sequence_name)
    annotator = _FrameAnnotator(sequence, dataset.domain, client, replay, detector, options)
    jobs = [(line, frame) for line, frame, _ in sequence.iter_checked() if frame is not None]
    report = SequenceReport(sequence_name)
    outcomes: dict[int, FrameOutcome] = {}
    lock = threading.Lock()

    def run(line: int, frame: Frame) -> None:
        outcome = annotator(line, frame)
        with lock:
            outcomes[line] = outcome
            report.count(outcome)
        if on_frame is not None:
            on_frame(outcome)

    workers = max(1, int(options.max_concurrency)) if replay is None else 1
    if workers == 1:
        for line, frame in jobs:
            run(line, frame)
    else:
        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="vlm")
        try:
            futures = [pool.submit(run, line, frame) for line, frame in jobs]
            done, _ = wait(futures, return_when=FIRST_EXCEPTION)
            for future in done:
                future.result()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    if write and outcomes:
        report.written = rewrite_frames(sequence.frames_path, outcomes)
    return report


def annotate_dataset(dataset: Dataset, sequences: list[str] | None = None, client: VlmClient | None = None,
                     replay: ReplayBackend | None = None, detector: Detector | None = None,
                     options: AnnotateOptions | None = None, on_frame: ProgressCallback | None = None,
                     write: bool = True) -> list[SequenceReport]:
    """Annotate the named sequences (default: the mapping sequences, then the test ones)."""
    names = sequences or (dataset.mapping_names + dataset.test_names)
    return [annotate_sequence(dataset, name, client, replay, detector, options, on_frame, write) for name in names]
