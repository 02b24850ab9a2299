"""The glue between a dataset sequence and a localizer: frames' annotations -> semantic
observations (perception filter -> scene string -> encoder, plus FCS class vectors), then one
``step`` per frame.

The localizer only sees what this module hands it, so it runs the same on recorded data, in the
simulator or behind a robot driver. :func:`run` is the one driver of a recorded sequence (kiss-icp's
``pipeline.run()`` is the model): load the semantic map and the query encoder -> observations ->
localize -> write the TUM estimate and the resolved config. ``vlmgloc localize`` and the
evaluation's runs (``eval.experiment.run_task``) both call it.

Which frames carry semantics: the frames that have an annotation, and of those every
``semantic.semantic_interval``-th (the 1st, 6th, 11th, ... annotated frame); the others get None.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import SEMANTIC_METHODS, Domain, Method, choices
from vlmgloc.config import Config
from vlmgloc.errors import AnnotationError, LocalizationError
from vlmgloc.filter.types import Estimate, Localizer, SemanticObservation
from vlmgloc.steps import StepObserver, step_record

__all__ = [
    "SemanticObservationBuilder",
    "semantic_frame_mask",
    "class_vector_of_items",
    "run_sequence",
    "SequenceRun",
    "PipelineResult",
    "load_semantic_map",
    "load_query_encoder",
    "build_observations",
    "write_estimate",
    "run",
]

if TYPE_CHECKING:
    from vlmgloc.data import CameraModel, Dataset, Frame
    from vlmgloc.perception.scene import SceneItem
    from vlmgloc.semantic.encoder import TextEncoder
    from vlmgloc.semantic.semantic_map import SemanticMap

log = logging.getLogger(__name__)


def semantic_frame_mask(frames: Sequence[Frame], interval: int) -> NDArray[np.bool_]:
    """(N,) True on the frames that get a semantic observation: every ``interval``-th annotated frame."""
    annotated = np.array([getattr(f, "annotation", None) is not None for f in frames], dtype=bool)
    rank = np.cumsum(annotated) - 1
    return annotated & (rank % max(int(interval), 1) == 0)


def class_vector_of_items(items: Sequence[SceneItem], class_names: Sequence[str]) -> NDArray[np.float64]:
    """(C, 3) per class: count, mean depth (NaN when no item of the class has one), mean bearing (0 when none).

    ``items`` are ``perception.scene.SceneItem``s (``cls``, ``depth``, ``bearing``); items of classes
    outside ``class_names`` are ignored.
    """
    index = {name: i for i, name in enumerate(class_names)}
    count = np.zeros(len(class_names))
    depth_sum = np.zeros(len(class_names))
    depth_n = np.zeros(len(class_names))
    bearing_sum = np.zeros(len(class_names))
    bearing_n = np.zeros(len(class_names))
    for item in items:
        c = index.get(item.cls) if item.cls is not None else None
        if c is None:
            continue
        count[c] += 1
        if item.depth is not None and math.isfinite(item.depth):
            depth_sum[c] += item.depth
            depth_n[c] += 1
        if item.bearing is not None and math.isfinite(item.bearing):
            bearing_sum[c] += item.bearing
            bearing_n[c] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = np.where(depth_n > 0, depth_sum / np.maximum(depth_n, 1), np.nan)
        bearing = np.where(bearing_n > 0, bearing_sum / np.maximum(bearing_n, 1), 0.0)
    return np.column_stack([count, depth, bearing])


class SemanticObservationBuilder:
    """Turns frames' annotations into :class:`SemanticObservation`s the way the map was built.

    Args:
        config: the resolved configuration (``perception`` for filtering and scene strings,
            ``semantic.semantic_interval`` for which frames get one).
        encoder: a ``TextEncoder`` (None: observations carry no embedding, enough for FCS-MCL).
        class_names: the semantic map's FCS class vocabulary (empty: no class vectors).
        camera: the dataset's ``CameraModel`` (box bearings for the class vectors), or None.
        domain: ``"lab"`` or ``"grocery"`` (how annotations are read).

    Grocery frames the VLM marked ``suitable_for_localization: false``, and frames whose trusted
    items come to nothing, get an observation with an empty text, no embedding and no class vector
    (nothing to weigh particles with); frames with no item of the class vocabulary get no class
    vector; an annotation that cannot be read is skipped with a warning.
    Embeddings are computed in batches, once per distinct scene string, and memoized.
    """

    def __init__(
        self,
        config: Config,
        encoder: TextEncoder | None,
        class_names: Sequence[str] | None,
        camera: CameraModel | None,
        domain: str,
    ):
        if domain not in tuple(Domain):
            raise LocalizationError(f"unknown domain '{domain}' (choose {choices(Domain)})")
        self.config = config
        self.encoder = encoder
        self.class_names = list(class_names or [])
        self.camera = camera
        self.domain = domain
        self._embeddings: dict[str, NDArray[np.float32]] = {}

    def scene(
        self, annotation: dict[str, Any] | None, where: str = ""
    ) -> tuple[str, NDArray[np.float64] | None] | None:
        """(scene string, class vector or None) of one frame's annotation; None when unreadable."""
        from vlmgloc.perception.annotations import GroceryAnnotation, annotation_from_dict
        from vlmgloc.perception.filtering import filter_annotation
        from vlmgloc.perception.scene import scene_items, scene_string_from_annotation

        if annotation is None:
            return None
        try:
            parsed = annotation_from_dict(annotation, self.domain)
        except AnnotationError as error:
            log.warning("%sskipping an unreadable annotation: %s", f"{where}: " if where else "", error)
            return None
        if isinstance(parsed, GroceryAnnotation) and parsed.suitable_for_localization is False:
            return "", None
        perception = self.config.perception
        text = scene_string_from_annotation(parsed, perception, self.camera)
        items = scene_items(filter_annotation(parsed, perception), perception, self.camera)
        vector = class_vector_of_items(items, self.class_names) if self.class_names and items else None
        if vector is not None and not vector[:, 0].any():
            vector = None  # nothing of the vocabulary seen: no evidence either way
        return text, vector

    def embed(self, texts: Sequence[str]) -> list[NDArray[np.float32] | None]:
        """Embeddings of ``texts`` (None without an encoder), encoding each new distinct text once."""
        if self.encoder is None:
            return [None] * len(texts)
        new = sorted({t for t in texts if t not in self._embeddings})
        if new:
            vectors = np.asarray(self.encoder.encode(new), dtype=np.float32)
            for text, vector in zip(new, vectors):
                self._embeddings[text] = vector
        return [self._embeddings[t] for t in texts]

    def build_observations(self, frames: Sequence[Frame]) -> list[SemanticObservation | None]:
        """One entry per frame: an observation on the semantic frames, None elsewhere."""
        mask = semantic_frame_mask(frames, self.config.semantic.semantic_interval)
        scenes: list[tuple[int, str, NDArray[np.float64] | None]] = []
        for i in map(int, np.flatnonzero(mask)):
            result = self.scene(frames[i].annotation, where=f"frame {i}")
            if result is not None:
                scenes.append((i, result[0], result[1]))
        embeddings = self.embed([text for _, text, _ in scenes])
        out: list[SemanticObservation | None] = [None] * len(frames)
        for (i, text, vector), embedding in zip(scenes, embeddings):
            out[i] = SemanticObservation(embedding if text else None, vector, text, float(frames[i].t))
        return out


class SequenceRun:
    """What :func:`run_sequence` returns; unpacks as ``t, estimates, per_frame``.

    Attributes:
        t: (N,) frame times.
        estimates: (N, 3) estimated poses, NaN rows where the localizer had no estimate.
        per_frame: the N :class:`Estimate`s.
        step_s: seconds spent inside ``localizer.step`` (the cached filter step: scans are turned into
            ``PreparedScan``s, the beam subsample, before the clock starts).
    """

    def __init__(
        self, t: NDArray[np.float64], estimates: NDArray[np.float64], per_frame: list[Estimate], step_s: float
    ):
        self.t = t
        self.estimates = estimates
        self.per_frame = per_frame
        self.step_s = step_s

    def __iter__(self) -> Iterator[NDArray[np.float64] | list[Estimate]]:
        return iter((self.t, self.estimates, self.per_frame))

    @property
    def hz(self) -> float:
        return len(self.t) / self.step_s if self.step_s > 0 else math.inf


def run_sequence(
    localizer: Localizer,
    frames: Sequence[Frame],
    observations: Sequence[SemanticObservation | None] | None,
    progress: bool | Callable[[int], None] = False,
    observer: StepObserver | None = None,
    image_of: Callable[[Frame], Path | None] | None = None,
) -> SequenceRun:
    """Step ``localizer`` through ``frames`` (odometry, scan, observation of each).

    Args:
        localizer: a fresh (or ``reset``) localizer.
        frames: ``vlmgloc.data.Frame``s in time order.
        observations: one entry per frame (from :meth:`SemanticObservationBuilder.build_observations`),
            or None for none at all (AMCL).
        progress: True for a rich progress bar, or a callback given the number of frames done.
        observer: given a :class:`vlmgloc.steps.StepRecord` after each step (live view, particle
            recorder; outside the timed filter step). The caller closes it.
        image_of: the image file of a frame (e.g. ``Sequence.image_path``), for the observer.

    Returns:
        A :class:`SequenceRun` (``t, estimates, per_frame = run_sequence(...)``).
    """
    n = len(frames)
    if observations is not None and len(observations) != n:
        raise LocalizationError(f"{len(observations)} observations for {n} frames")
    t = np.array([f.t for f in frames], dtype=np.float64)
    estimates = np.full((n, 3), np.nan)
    per_frame: list[Estimate] = []
    step_s = 0.0
    bar = None
    if progress is True:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        bar = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            transient=True,
        )
        task = bar.add_task("localizing", total=n)
        bar.start()
    try:
        for i, frame in enumerate(frames):
            observation = None if observations is None else observations[i]
            scan = frame.scan
            prepare = getattr(localizer, "prepare_scan", None)
            if prepare is not None and scan is not None:
                scan = prepare(scan)  # beam subsample, outside the timed filter step
            started = time.perf_counter()
            estimate = localizer.step(frame.odom_array(), scan, observation)
            step_s += time.perf_counter() - started
            per_frame.append(estimate)
            if estimate.pose is not None:
                estimates[i] = estimate.pose
            if observer is not None:
                image = image_of(frame) if image_of is not None else None
                observer.on_step(step_record(i, frame, estimate, localizer, observation, image))
            if bar is not None:
                bar.update(task, advance=1)
            elif callable(progress):
                progress(i + 1)
    finally:
        if bar is not None:
            bar.stop()
    return SequenceRun(t, estimates, per_frame, step_s)


# --------------------------------------------------------------------------- the driver
@dataclass
class PipelineResult:
    """What :func:`run` did: the run itself and the files it wrote."""

    run: SequenceRun
    method: Method
    observations: list[SemanticObservation | None] | None
    estimate_path: Path | None = None
    config_path: Path | None = None

    @property
    def has_pose(self) -> NDArray[np.bool_]:
        """(N,) frames with an estimate."""
        return np.all(np.isfinite(self.run.estimates), axis=1)

    @property
    def semantic_steps(self) -> int:
        return 0 if self.observations is None else sum(o is not None for o in self.observations)


def load_semantic_map(
    dataset: Dataset, folder: Path | None = None, warn: Callable[[str], None] | None = None
) -> SemanticMap:
    """The dataset's semantic map (default ``DATASET/semantic_map``), checked against its occupancy map.

    A map built for another camera than the dataset's is used with a warning (``warn``, default: the log).
    """
    from vlmgloc.semantic.semantic_map import SemanticMap
    from vlmgloc.semantic.visibility import map_camera_mismatch

    semantic_map = SemanticMap.load(
        folder if folder is not None else dataset.root / "semantic_map", occupancy_map=dataset.map
    )
    mismatch = map_camera_mismatch(semantic_map.visibility, dataset.camera)
    if mismatch is not None:
        (warn or log.warning)(mismatch)
    return semantic_map


def load_query_encoder(
    config: Config, semantic_map: SemanticMap, encoder_name: str | None = None, folder: Path | None = None
) -> TextEncoder:
    """The query encoder: ``encoder_name`` (minilm, hashing or a LoRA adapter folder), else the one the
    map was built with; it must match the map's. ``config.encoder`` is updated to what was loaded."""
    from vlmgloc.errors import SemanticMapError
    from vlmgloc.semantic.encoder import load_encoder

    if encoder_name is not None:
        if encoder_name.lower() == "hashing":
            config.encoder.model, config.encoder.adapter = "hashing", None
        elif encoder_name.lower() in ("minilm", "all-minilm-l6-v2"):
            config.encoder.model, config.encoder.adapter = "all-MiniLM-L6-v2", None
        else:
            config.encoder.adapter = str(Path(encoder_name).expanduser())
    else:
        built_with = semantic_map.config.get("encoder") if isinstance(semantic_map.config, dict) else None
        if isinstance(built_with, dict):
            config.encoder.model = str(built_with.get("model", config.encoder.model))
            config.encoder.adapter = built_with.get("adapter")
    encoder = load_encoder(config.encoder)
    if semantic_map.encoder_fingerprint and encoder.fingerprint != semantic_map.encoder_fingerprint:
        raise SemanticMapError(
            f"semantic map was built with encoder '{semantic_map.encoder_fingerprint}', but the query encoder is "
            f"'{encoder.fingerprint}': pass the matching --encoder or rebuild the map",
            path=folder,
        )
    return encoder


def build_observations(
    dataset: Dataset, frames: Sequence[Frame], config: Config, semantic_map: SemanticMap, encoder: TextEncoder | None
) -> list[SemanticObservation | None]:
    """One semantic observation per frame (None off the semantic interval); no encoder: class vectors only."""
    builder = SemanticObservationBuilder(config, encoder, semantic_map.class_names, dataset.camera, dataset.domain)
    return builder.build_observations(frames)


def write_estimate(out: Path, run: SequenceRun, config: Config | None = None) -> tuple[Path, Path | None]:
    """The TUM estimate (frames before the first estimate are absent) and, given ``config``, the resolved
    config beside it as ``<stem>.config.yaml``."""
    from vlmgloc.config import save_config
    from vlmgloc.data import write_tum

    has_pose = np.all(np.isfinite(run.estimates), axis=1)
    write_tum(out, run.t[has_pose], run.estimates[has_pose])
    config_path = None if config is None else save_config(config, out.with_name(out.stem + ".config.yaml"))
    return out, config_path


def run(
    dataset: Dataset,
    sequence: str,
    method: str,
    config: Config,
    *,
    seed: int = 0,
    out: Path | None = None,
    save_config: bool = True,
    frames: Sequence[Frame] | None = None,
    semantic_map: SemanticMap | None = None,
    encoder: TextEncoder | None = None,
    observations: Sequence[SemanticObservation | None] | None = None,
    progress: bool | Callable[[int], None] = False,
    observer: StepObserver | None = None,
) -> PipelineResult:
    """Localize one recorded sequence: load -> observations -> localize -> write.

    Whatever the caller already holds is used as given (the evaluation passes its cached frames,
    semantic map and observations); the rest is loaded here: the sequence's frames, the dataset's
    semantic map (semantic methods), the encoder the map was built with (VLM-GLoc) and the
    observations. The filter's random draws all come from ``np.random.default_rng(seed)``.

    Args:
        out: write the estimate trajectory here (TUM) and, with ``save_config``, the resolved config beside it.
        observer: given each step (:func:`run_sequence`; the live view, particle recordings).
    """
    from vlmgloc.filter.localizer import make_localizer

    if method not in tuple(Method):
        raise LocalizationError(f"unknown method '{method}' (choose from {', '.join(Method)})")
    chosen = Method(method)
    if frames is None:
        frames = dataset.sequence(sequence).load()
    if not frames:
        raise LocalizationError(f"sequence '{sequence}' has no usable frames", path=dataset.root)
    if chosen in SEMANTIC_METHODS:
        if semantic_map is None:
            semantic_map = load_semantic_map(dataset)
        if observations is None:
            if chosen == Method.VLMGLOC and encoder is None:
                encoder = load_query_encoder(config, semantic_map)
            observations = build_observations(
                dataset, frames, config, semantic_map, encoder if chosen == Method.VLMGLOC else None
            )
    else:
        semantic_map, observations = None, None
    localizer = make_localizer(chosen, dataset.map, semantic_map, config, np.random.default_rng(seed))
    result = run_sequence(
        localizer,
        frames,
        observations,
        progress=progress,
        observer=observer,
        image_of=dataset.sequence(sequence).image_path if observer is not None else None,
    )
    estimate_path = config_path = None
    if out is not None:
        estimate_path, config_path = write_estimate(out, result, config if save_config else None)
    return PipelineResult(
        result, chosen, None if observations is None else list(observations), estimate_path, config_path
    )
