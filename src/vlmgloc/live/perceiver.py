"""One-call perception for a live robot: ``Perceiver.describe(image, depth) -> SemanticObservation``.

backend -> lenient parse -> (depth fill) -> perception filters -> scene string -> embedding (+ FCS
class vector), exactly as the semantic map's strings were made (``vlmgloc.pipeline``'s builder).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.filter.types import SemanticObservation

if TYPE_CHECKING:
    from vlmgloc.data import CameraModel
    from vlmgloc.filter.semantic_model import SemanticMapLike
    from vlmgloc.perception.perceiver import ImageAnnotator
    from vlmgloc.perception.vlm.base import ImageInput
    from vlmgloc.semantic.encoder import TextEncoder

__all__ = ["Perceiver", "EMBEDDING_CACHE_SIZE"]

EMBEDDING_CACHE_SIZE = 4096
"""Distinct scene strings whose embeddings are kept (least recently used dropped): a robot running for
days sees ever new strings, and each one costs 1.5 KB."""


class Perceiver:
    """Camera image in, semantic observation out.

    Args:
        annotator: a ``vlmgloc.perception.perceiver.ImageAnnotator`` (None: only
            :meth:`observation` of ready-made annotations works).
        config: the resolved configuration (perception filters and scene strings).
        encoder: the query ``TextEncoder`` (must be the semantic map's; None: no embeddings, FCS only).
        class_names: the semantic map's FCS class vocabulary.
        camera: the ``CameraModel`` (box bearings), or None.
        domain: ``"lab"`` or ``"grocery"``.
    """

    def __init__(
        self,
        annotator: ImageAnnotator | None,
        config: Config,
        encoder: TextEncoder | None,
        class_names: Sequence[str] | None,
        camera: CameraModel | None,
        domain: str,
    ):
        from vlmgloc.pipeline import SemanticObservationBuilder

        self.annotator = annotator
        self.encoder = encoder
        self.builder = SemanticObservationBuilder(config, None, class_names, camera, domain)
        self.last_info: dict[str, Any] = {}
        self._embeddings: OrderedDict[str, NDArray[np.float32]] = OrderedDict()

    @classmethod
    def for_map(
        cls,
        annotator: ImageAnnotator | None,
        config: Config,
        encoder: TextEncoder | None,
        semantic_map: SemanticMapLike | None,
        camera: CameraModel | None,
        domain: str,
    ) -> Perceiver:
        """A perceiver whose class vocabulary is the semantic map's."""
        return cls(annotator, config, encoder, getattr(semantic_map, "class_names", None), camera, domain)

    def observation(self, annotation: dict[str, Any] | None, stamp: float) -> SemanticObservation | None:
        """The observation of a ready-made annotation dict (the contract's ``annotation``); None when
        it cannot be read (logged)."""
        scene = self.builder.scene(annotation, where=f"annotation at {stamp:.3f} s")
        if scene is None:
            return None
        text, vector = scene
        return SemanticObservation(self.embed(text), vector, text, float(stamp))

    def embed(self, text: str) -> NDArray[np.float32] | None:
        """The encoder's embedding of ``text`` (None for "" or without an encoder), LRU-cached."""
        if not text or self.encoder is None:
            return None
        cached = self._embeddings.get(text)
        if cached is not None:
            self._embeddings.move_to_end(text)
            return cached
        vector = np.asarray(self.encoder.encode([text]), dtype=np.float32)[0]
        self._embeddings[text] = vector
        if len(self._embeddings) > EMBEDDING_CACHE_SIZE:
            self._embeddings.popitem(last=False)
        return vector

    def describe(
        self, image: ImageInput, depth: NDArray[np.float64] | None = None, stamp: float = 0.0, key: str | None = None
    ) -> SemanticObservation | None:
        """Ask the VLM about ``image`` (encoded bytes or PIL) and return what the filter needs.

        None when the VLM failed (``last_info`` says why); an empty scene gives an observation with
        an empty text and no embedding.
        """
        from vlmgloc.errors import VlmGlocError
        from vlmgloc.perception.annotations import annotation_to_dict

        if self.annotator is None:
            raise VlmGlocError("this perceiver has no VLM (annotator=None): pass annotations instead")
        result = self.annotator.annotate(image, depth, key=key)
        self.last_info = dict(result.info) | {"status": result.status}
        if result.annotation is None:
            return None
        return self.observation(annotation_to_dict(result.annotation), stamp)
