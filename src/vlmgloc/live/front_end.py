"""One-call perception for a live robot: ``Perceiver.describe(image, depth) -> SemanticObservation``.

backend -> lenient parse -> (depth fill) -> perception filters -> scene string -> embedding (+ FCS
class vector), exactly as the semantic map's strings were made
(``vlmgloc.semantic.observations.SemanticObservationBuilder``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.semantic.observations import SemanticObservationBuilder

if TYPE_CHECKING:
    from vlmgloc.data import CameraModel
    from vlmgloc.filter.semantic_model import SemanticMapLike
    from vlmgloc.perception.perceiver import ImageAnnotator
    from vlmgloc.perception.vlm.base import ImageInput
    from vlmgloc.semantic.encoder import TextEncoder

__all__ = ["Perceiver"]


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
        builder: an existing builder to share (its memo) instead of a new one from the arguments above
            (``vlmgloc.localization.Localization.perceiver``).
    """

    def __init__(
        self,
        annotator: ImageAnnotator | None,
        config: Config,
        encoder: TextEncoder | None,
        class_names: Sequence[str] | None,
        camera: CameraModel | None,
        domain: str,
        *,
        builder: SemanticObservationBuilder | None = None,
    ):
        self.annotator = annotator
        self.builder = builder or SemanticObservationBuilder(config, encoder, class_names, camera, domain)
        self.encoder = self.builder.encoder
        self.last_info: dict[str, Any] = {}

    @classmethod
    def from_builder(cls, annotator: ImageAnnotator | None, builder: SemanticObservationBuilder) -> Perceiver:
        """A perceiver that makes observations with ``builder`` (and shares its embedding memo)."""
        b = builder
        return cls(annotator, b.config, b.encoder, b.class_names, b.camera, b.domain, builder=b)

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
        return self.builder.observation(annotation, stamp)

    def embed(self, text: str) -> NDArray[np.float32] | None:
        """The encoder's embedding of ``text`` (None for "" or without an encoder), memoized."""
        return self.builder.embed([text])[0]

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
