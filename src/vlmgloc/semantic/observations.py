"""Annotations -> :class:`SemanticObservation`s, made exactly as the semantic map's strings were made.

perception filters -> scene string -> query embedding (the map's encoder), plus FCS class vectors.
One builder serves every entry point: a recorded sequence at once (:meth:`build_observations`,
batched encoding: ``vlmgloc localize``, the evaluation's observation cache) and one annotation at a
time (:meth:`observation`: the live core's ``on_annotation``, ``vlmgloc.live.Perceiver``).

Which frames of a recorded sequence carry semantics: the frames that have an annotation, and of those
every ``semantic.semantic_interval``-th (the 1st, 6th, 11th, ... annotated frame; the paper's rule).
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain, choices
from vlmgloc.config import Config
from vlmgloc.errors import AnnotationError, LocalizationError
from vlmgloc.filter.types import SemanticObservation

if TYPE_CHECKING:
    from vlmgloc.data import CameraModel, Frame
    from vlmgloc.perception.scene import SceneItem
    from vlmgloc.semantic.encoder import TextEncoder

__all__ = [
    "EMBEDDING_CACHE_SIZE",
    "EmbeddingMemo",
    "SemanticObservationBuilder",
    "semantic_frame_mask",
    "class_vector_of_items",
]

log = logging.getLogger(__name__)

EMBEDDING_CACHE_SIZE = 4096
"""Distinct scene strings whose embeddings are kept (least recently used dropped): a robot running for
days sees ever new strings, and each one costs 1.5 KB."""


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


class EmbeddingMemo:
    """The encoder's embeddings of scene strings, each new distinct string encoded once (in one batch
    per call), the ``capacity`` most recently used kept."""

    def __init__(self, encoder: TextEncoder, capacity: int | None = None):
        self.encoder = encoder
        self.capacity = EMBEDDING_CACHE_SIZE if capacity is None else int(capacity)
        self._vectors: OrderedDict[str, NDArray[np.float32]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._vectors)

    def embed(self, texts: Sequence[str]) -> list[NDArray[np.float32]]:
        """One embedding per text (repeats and known texts are not encoded again)."""
        found: dict[str, NDArray[np.float32]] = {}
        for text in texts:
            vector = self._vectors.get(text)
            if vector is not None:
                self._vectors.move_to_end(text)
                found[text] = vector
        new = sorted({t for t in texts if t not in found})
        if new:
            vectors = np.asarray(self.encoder.encode(new), dtype=np.float32)
            for text, vector in zip(new, vectors):
                found[text] = self._vectors[text] = vector
        while len(self._vectors) > self.capacity:
            self._vectors.popitem(last=False)
        return [found[t] for t in texts]


class SemanticObservationBuilder:
    """Turns annotations into :class:`SemanticObservation`s the way the map was built.

    Args:
        config: the resolved configuration (``perception`` for filtering and scene strings,
            ``semantic.semantic_interval`` for which frames of a sequence get one).
        encoder: a ``TextEncoder`` (None: observations carry no embedding, enough for FCS-MCL).
        class_names: the semantic map's FCS class vocabulary (empty: no class vectors).
        camera: the dataset's ``CameraModel`` (box bearings for the class vectors), or None.
        domain: ``"lab"`` or ``"grocery"`` (how annotations are read).

    Grocery frames the VLM marked ``suitable_for_localization: false``, and frames whose trusted
    items come to nothing, get an observation with an empty text, no embedding and no class vector
    (nothing to weigh particles with); frames with no item of the class vocabulary get no class
    vector; an annotation that cannot be read is skipped with a warning.
    Embeddings go through one :class:`EmbeddingMemo` (each distinct scene string encoded once).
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
        self.memo = None if encoder is None else EmbeddingMemo(encoder)

    def scene(
        self, annotation: dict[str, Any] | None, where: str = ""
    ) -> tuple[str, NDArray[np.float64] | None] | None:
        """(scene string, class vector or None) of one annotation; None when unreadable."""
        from vlmgloc.perception.annotations import GroceryAnnotation
        from vlmgloc.perception.filtering import filter_annotation
        from vlmgloc.perception.parsing import annotation_from_dict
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
        """Embeddings of ``texts`` (None for "" and without an encoder)."""
        if self.memo is None:
            return [None] * len(texts)
        wanted = [t for t in texts if t]
        vectors = dict(zip(wanted, self.memo.embed(wanted)))
        return [vectors.get(t) for t in texts]

    def observation(self, annotation: dict[str, Any] | None, stamp: float) -> SemanticObservation | None:
        """The observation of one annotation taken at ``stamp``; None when it cannot be read (logged)."""
        scene = self.scene(annotation, where=f"annotation at {stamp:.3f} s")
        if scene is None:
            return None
        text, vector = scene
        return SemanticObservation(self.embed([text])[0], vector, text, float(stamp))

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
            out[i] = SemanticObservation(embedding, vector, text, float(frames[i].t))
        return out
