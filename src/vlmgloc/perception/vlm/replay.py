"""A back end that answers with annotations already stored in a dataset (the simulator's, an earlier run's).

The stored annotation is turned back into the text a VLM would have written (lab: the JSON array the
lab prompt asks for; grocery: the ``{"products", "suitable_for_localization"}`` object), so the whole
annotate pipeline, parser included, runs offline and for free. Frames are matched by sequence name
and timestamp (:meth:`ReplayBackend.response_for`); :meth:`ReplayBackend.generate` matches by the
bytes of the frame's image for callers that only have the image.
"""

from __future__ import annotations

import bisect
import hashlib
import threading
from typing import Any

from vlmgloc.categories import Domain
from vlmgloc.data import Dataset, Frame
from vlmgloc.errors import VlmBackendError
from vlmgloc.jsonio import dumps_json
from vlmgloc.perception.vlm.base import (
    ImageInput,
    PermanentVlmError,
    VlmResponse,
    image_bytes,
)

__all__ = ["ReplayBackend", "annotation_as_answer_text"]

_TIME_TOLERANCE_S = 1e-6


def annotation_as_answer_text(annotation: dict[str, Any], domain: str) -> str:
    """The answer text the domain's prompt asks for, rebuilt from a stored annotation dict."""
    if domain == Domain.LAB:
        objects = annotation.get("objects", annotation if isinstance(annotation, list) else [])
        return dumps_json(objects, compact=False)
    return dumps_json(
        {
            "products": annotation.get("products", []),
            "suitable_for_localization": bool(
                annotation.get("suitable_for_localization", bool(annotation.get("products")))
            ),
        },
        compact=False,
    )


class ReplayBackend:
    """Stored annotations of ``source`` served as VLM answers (no network, no cost).

    Args:
        source: the dataset whose frames hold the annotations.
        sequences: which sequences to index (default: all of them).
    """

    name = "replay"

    def __init__(self, source: Dataset, sequences: list[str] | None = None):
        self.source = source
        self.domain = source.domain
        self.model = f"replay:{source.name}"
        names = sequences if sequences is not None else source.mapping_names + source.test_names
        self._by_time: dict[str, list[tuple[float, dict[str, Any]]]] = {}
        self._image_paths: list[tuple[str, Frame]] = []
        for name in names:
            sequence = source.sequence(name)
            stored: list[tuple[float, dict[str, Any]]] = []
            for frame in sequence.frames():
                if frame.annotation is not None:
                    stored.append((frame.t, frame.annotation))
                    if frame.image is not None:
                        self._image_paths.append((name, frame))
            self._by_time[name] = stored
        self._by_image: dict[str, dict[str, Any]] | None = None
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"ReplayBackend({self.source.root})"

    def __len__(self) -> int:
        return sum(len(v) for v in self._by_time.values())

    @property
    def stored_images(self) -> int:
        """How many annotated frames have an image file to match a request's bytes against."""
        return len(self._image_paths)

    def parameters(self) -> dict[str, Any]:
        return {"backend": self.name}

    def _answer(self, annotation: dict[str, Any]) -> VlmResponse:
        return VlmResponse(
            text=annotation_as_answer_text(annotation, self.domain),
            model=self.model,
            latency_s=0.0,
            raw_metadata={"replayed": True},
        )

    def lookup(self, sequence: str, t: float) -> dict[str, Any] | None:
        """The stored annotation of the frame of ``sequence`` at time ``t``, or None."""
        stored = self._by_time.get(sequence)
        if not stored:
            return None
        i = bisect.bisect_left(stored, t - _TIME_TOLERANCE_S, key=lambda item: item[0])
        if i < len(stored) and abs(stored[i][0] - t) <= _TIME_TOLERANCE_S:
            return stored[i][1]
        return None

    def response_for(self, sequence: str, frame: Frame) -> VlmResponse | None:
        """The stored answer for ``frame`` of ``sequence`` (matched by timestamp), or None."""
        annotation = self.lookup(sequence, frame.t)
        return None if annotation is None else self._answer(annotation)

    def _image_index(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            if self._by_image is None:
                index: dict[str, dict[str, Any]] = {}
                for name, frame in self._image_paths:
                    path = self.source.sequence(name).image_path(frame)
                    if path is not None and path.is_file():
                        index[hashlib.sha256(path.read_bytes()).hexdigest()] = frame.annotation or {}
                self._by_image = index
            return self._by_image

    def generate(self, images: list[ImageInput], prompt: str, schema: dict[str, Any] | None = None) -> VlmResponse:
        """The stored answer for the frame whose image file has exactly these bytes."""
        if len(images) != 1:
            raise VlmBackendError(f"the replay back end answers for one frame image at a time, got {len(images)}")
        digest = hashlib.sha256(image_bytes(images[0])).hexdigest()
        annotation = self._image_index().get(digest)
        if annotation is None:
            raise PermanentVlmError(f"no stored annotation in {self.source.root} for this image", reason="not_stored")
        return self._answer(annotation)
