"""The annotate pipeline: every frame of a dataset's sequences through a VLM, answers into ``frames.jsonl``.

Per frame (lab): the whole image and the lab prompt. Per frame (grocery): the detector's boxes,
crop grids labelled C0, C1, ..., the grocery prompt with ``{n}``, and each product the VLM names
mapped back to its box. Both then: parse (``perception.parsing.parse_vlm_text`` repairs what it
safely can), re-ask once when nothing trustworthy came back, and fill ``depth_m`` from the depth
image (median of the valid pixels in the box) when the frame has one.

Every answer goes through the SQLite cache, so a run killed halfway resumes where it stopped
without a repeated request. A frame that fails is marked (``vlm.status = "failed"``, the raw text
kept) and never stops the run; only a back end that cannot work at all (rejected key, unknown
model) stops it. A failed or empty answer never replaces an annotation already on disk (the
outcome goes to ``vlm_last_attempt`` instead). One run at a time may annotate a sequence
(:class:`SequenceLock`); ``frames.jsonl`` is rewritten atomically (unique temp file, rename) once
the sequence is done, keeping its mode and owner (a symbolic link is written through: the file it
points to is replaced), and lines this pipeline cannot read are written back unchanged, each one
reported (a warning naming the line and the reason, counted as ``unreadable``).
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain
from vlmgloc.data import Dataset, Frame
from vlmgloc.data.dataset import Sequence
from vlmgloc.data.depth import load_depth_image, open_image
from vlmgloc.errors import AnnotationError, DatasetError, VlmBackendError, VlmGlocError
from vlmgloc.perception.annotations import GroceryAnnotation, GroceryProduct, annotation_to_dict
from vlmgloc.perception.detector import Detector
from vlmgloc.perception.grid import compose_grids, normalize_crop_id
from vlmgloc.perception.parsing import MAX_ITEMS_PER_ANSWER, ParseResult, parse_vlm_text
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
    "needs_reask",
    "rewrite_frames",
    "SequenceLock",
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
        max_objects_per_answer: objects kept of one answer, the first ones (``perception.max_objects_per_answer``);
            an answer with more is stored capped and counted in the report's ``capped``.
    """

    prompt_path: str | Path | None = None
    structured: bool = True
    reask: bool = True
    max_concurrency: int = 4
    depth_scale_m: float = 0.001
    tile_px: int = 224
    max_crops_per_grid: int = 48
    crop_pad: float = 0.05
    max_objects_per_answer: int = MAX_ITEMS_PER_ANSWER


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
    unreadable: int = 0
    capped: int = 0
    written: Path | None = None

    def count(self, outcome: FrameOutcome) -> None:
        self.frames += 1
        if outcome.status in ("ok", "partial", "failed", "skipped"):
            setattr(self, outcome.status, getattr(self, outcome.status) + 1)
        if outcome.info.get("reasked"):
            self.reasked += 1
        if outcome.info.get("capped"):
            self.capped += 1


def _sendable_image(path: Path) -> Any:
    """The image file's bytes as they are when a VLM reads the format (PNG, JPEG, WebP, ...), else decoded."""
    with open_image(path) as image:  # the pixel limit, checked before anything is decoded or sent
        data = path.read_bytes()
        try:
            image_mime_type(data)
            return data
        except VlmBackendError:
            return image.convert("RGB")


def _summary(result: ParseResult) -> dict[str, Any]:
    info: dict[str, Any] = {"kept": result.kept, "dropped": result.dropped}
    if result.problems:
        info["problems"] = result.problems[:_MAX_PROBLEMS_KEPT]
    if result.repairs:
        info["repairs"] = list(result.repairs)
    if result.truncated:
        info["truncated"] = True
    if result.capped:
        info["capped"] = result.capped
    return info


class _FrameAnnotator:
    """Turns one frame into a :class:`FrameOutcome` (thread-safe: no shared mutable state but the client)."""

    def __init__(
        self,
        sequence: Sequence,
        domain: str,
        client: VlmClient | None,
        replay: ReplayBackend | None,
        detector: Detector | None,
        options: AnnotateOptions,
    ):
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
        options = self.options
        return ask_parsed(
            self.client, images, prompt, self.domain, self.schema, options.reask, options.max_objects_per_answer
        )

    def _depth(self, frame: Frame) -> NDArray[np.float32] | None:
        path = self.sequence.depth_path(frame)
        if path is None:
            return None
        try:
            return load_depth_image(path, self.options.depth_scale_m)
        except DatasetError as error:
            log.warning("%s; depth_m left as the answer gave it", error)
            return None

    def _meta(self, answer: Answer | None) -> dict[str, Any]:
        if self.replay is not None:
            name, model = self.replay.name, self.replay.model
        else:
            assert self.client is not None  # the annotator has a replay or a client
            name, model = self.client.backend.name, self.client.backend.model
        info: dict[str, Any] = {"backend": name, "model": model}
        if answer is not None and answer.response is not None:
            info.update(
                cached=answer.cached,
                latency_s=round(answer.response.latency_s, 3),
                finish_reason=answer.response.finish_reason,
            )
        return info

    def __call__(self, line: int, frame: Frame) -> FrameOutcome:
        try:
            if self.replay is not None:
                return self._replayed(line, frame)
            if frame.image is None:
                return FrameOutcome(line, "skipped", info={"reason": "no image"})
            if self.domain == Domain.LAB:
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
        result = parse_vlm_text(response.text, self.domain, max_items=self.options.max_objects_per_answer)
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
        path = self.sequence.image_path(frame)
        assert path is not None
        if not path.is_file():
            return FrameOutcome(line, "failed", info={"failure": "missing_image", "message": f"{path} not found"})
        with open_image(path) as opened:
            image = opened.convert("RGB")
        if self.detector is None:
            raise AnnotationError("the grocery front end needs a product detector (--detector or --boxes)")
        detections = self.detector.detect(image, key=f"{self.sequence.name}/{frame.image}")
        if not detections:
            empty = GroceryAnnotation((), suitable_for_localization=False)
            return FrameOutcome(line, "ok", annotation_to_dict(empty), self._meta(None) | {"crops": 0})
        grids = compose_grids(
            image,
            [d.box for d in detections],
            tile_px=self.options.tile_px,
            max_per_grid=self.options.max_crops_per_grid,
            pad=self.options.crop_pad,
        )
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
        annotation = _with_depth(
            GroceryAnnotation(tuple(products), suitable_for_localization=suitable and bool(products)),
            self._depth(frame),
        )
        info = self._meta(last) | info
        status = "partial" if failures or info["dropped"] else "ok"
        if failures:
            info["failed_grids"] = len(failures)
            info["failure"] = failures[0].failure
        return FrameOutcome(line, status, annotation_to_dict(annotation), info)


def _item_count(annotation: Any) -> int:
    """Objects or products in a stored annotation (0 for anything unreadable)."""
    if not isinstance(annotation, dict):
        return 0
    items = annotation.get("objects", annotation.get("products"))
    return len(items) if isinstance(items, list) else 0


def _keeps_previous(outcome: FrameOutcome, previous: Any) -> bool:
    """Whether this run's outcome must not replace the annotation already on disk.

    A failed frame, a frame whose grids partly failed, and an empty answer never replace an
    annotation that holds items: nothing already annotated is ever lost to a bad run.
    """
    if _item_count(previous) == 0:
        return False
    if outcome.status == "failed" or outcome.info.get("failed_grids"):
        return True
    return outcome.annotation is not None and _item_count(outcome.annotation) == 0


def rewrite_frames(path: Path, outcomes: dict[int, FrameOutcome]) -> Path:
    """Write ``outcomes`` into ``frames.jsonl`` atomically (unique temp file, fsync, rename).

    A skipped frame keeps its line unchanged. A new answer replaces the annotation with
    ``vlm = {"status": ..., ...}``; a failed (or empty) answer never replaces an annotation already
    on disk: that annotation and its ``vlm`` record stay, and the run's outcome goes to
    ``vlm_last_attempt`` (a failed frame without an earlier annotation gets ``vlm.status =
    "failed"`` with the raw text). Lines without an outcome (ones the dataset reader skips) are
    copied unchanged. Call it only under :class:`SequenceLock`.
    """
    from vlmgloc.jsonio import atomic_write_text, dumps_json

    lines: list[str] = []
    with path.open("r", encoding="utf-8", errors="surrogateescape") as source:
        for number, raw in enumerate(source, start=1):
            outcome = outcomes.get(number)
            if outcome is None or outcome.status == "skipped":
                lines.append(raw if raw.endswith("\n") else raw + "\n")
                continue
            data = json.loads(raw)
            record = {"status": outcome.status} | outcome.info
            if _keeps_previous(outcome, data.get("annotation")):
                data["vlm_last_attempt"] = record | (
                    {"status": "empty"} if outcome.status != "failed" and not outcome.info.get("failed_grids") else {}
                )
            else:
                if outcome.annotation is None:
                    data.pop("annotation", None)
                else:
                    data["annotation"] = outcome.annotation
                data["vlm"] = record
                data.pop("vlm_last_attempt", None)
            lines.append(dumps_json(data) + "\n")
    return atomic_write_text(path, "".join(lines), encoding="utf-8", errors="surrogateescape")


class SequenceLock:
    """One annotate writer per sequence: an exclusive ``flock`` on ``.frames.jsonl.lock`` beside the frames.

    The lock file holds the owner's pid, so a second run fails at once with "already being
    annotated by pid N". The operating system drops the lock when its process dies (even by
    ``kill -9``), so a stale lock file never blocks a later run.
    """

    def __init__(self, frames_path: Path):
        from vlmgloc.jsonio import write_target

        self.frames_path = frames_path
        target = write_target(frames_path)  # a symlinked frames.jsonl: the lock sits beside the file written
        self.path = target.with_name("." + target.name + ".lock")
        self._handle: Any = None

    def _owner(self) -> str:
        try:
            text = self.path.read_text(encoding="utf-8").strip()
        except OSError:
            return "another process"
        return f"pid {text}" if text.isdigit() else "another process"

    def acquire(self) -> SequenceLock:
        import fcntl

        while True:
            handle = open(self.path, "a+", encoding="utf-8")  # noqa: SIM115 (held until release)
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                raise DatasetError(
                    f"this sequence is already being annotated by {self._owner()}; wait for it "
                    "to finish (or stop it) and run again",
                    path=self.frames_path,
                ) from None
            try:
                same = os.fstat(handle.fileno()).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:  # not a lock file the previous owner unlinked after we opened it
                break
            handle.close()
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        self._handle = handle
        return self

    def release(self) -> None:
        if self._handle is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> SequenceLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


ProgressCallback = Callable[[FrameOutcome], None]


def annotate_sequence(
    dataset: Dataset,
    sequence_name: str,
    client: VlmClient | None = None,
    replay: ReplayBackend | None = None,
    detector: Detector | None = None,
    options: AnnotateOptions | None = None,
    on_frame: ProgressCallback | None = None,
    write: bool = True,
) -> SequenceReport:
    """Annotate every readable frame of one sequence; ``frames.jsonl`` rewritten at the end if ``write``.

    Exactly one of ``client`` (a real back end behind the cache) and ``replay`` is given.
    """
    if (client is None) == (replay is None):
        raise VlmGlocError("annotate needs exactly one of a VLM client or a replay source")
    options = options or AnnotateOptions()
    if dataset.domain == Domain.GROCERY and replay is None and detector is None:
        raise VlmGlocError("grocery frames need a product detector (--detector-weights or --boxes-file)")
    sequence = dataset.sequence(sequence_name)
    with SequenceLock(sequence.frames_path):
        return _annotate_locked(sequence, dataset.domain, client, replay, detector, options, on_frame, write)


def _annotate_locked(
    sequence: Sequence,
    domain: str,
    client: VlmClient | None,
    replay: ReplayBackend | None,
    detector: Detector | None,
    options: AnnotateOptions,
    on_frame: ProgressCallback | None,
    write: bool,
) -> SequenceReport:
    annotator = _FrameAnnotator(sequence, domain, client, replay, detector, options)
    report = SequenceReport(sequence.name)
    jobs: list[tuple[int, Frame]] = []
    for line, frame, problem in sequence.iter_checked():
        if frame is not None:
            jobs.append((line, frame))
        else:  # the line stays as it is in frames.jsonl; the user hears why it was not annotated
            report.unreadable += 1
            log.warning("%s:%d: frame not annotated (left as it is): %s", sequence.frames_path, line, problem)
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
    try:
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
                if client is not None:
                    client.cancel()  # in-flight requests stop within a fraction of a second, no more retries
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
    except BaseException:
        if client is not None:
            client.cancel()
        raise
    if write and outcomes:
        report.written = rewrite_frames(sequence.frames_path, outcomes)
    return report
