"""On-disk cache of a sequence's semantic observations (scene strings, query embeddings, class vectors).

Query embeddings depend only on the sequence, the encoder and the perception settings, not on the
seed or the method, so they are computed once (in the main process, where the encoder lives) and
stored as ``.npz`` (no pickles). Workers read them back as ``SemanticObservation`` lists without
importing torch.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import VlmGlocError
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.semantic.semantic_map_io import pack_strings, unpack_strings

__all__ = ["ObservationTable"]

_FORMAT = 1


@dataclass
class ObservationTable:
    """Per-frame observations of one sequence, as arrays.

    Attributes:
        present: (N,) frames that have an observation at all.
        stamps: (N,) frame times.
        texts: N scene strings ("" where nothing was seen or there is no observation).
        embeddings: (N, D) float32, zero rows where ``has_embedding`` is False.
        has_embedding: (N,) whether the observation carried an embedding (it may be the zero vector).
        class_vectors: (N, C, 3) float64, meaningful where ``has_class_vector``.
        has_class_vector: (N,).
    """

    present: NDArray[np.bool_]
    stamps: NDArray[np.float64]
    texts: list[str]
    embeddings: NDArray[np.float32]
    has_embedding: NDArray[np.bool_]
    class_vectors: NDArray[np.float64]
    has_class_vector: NDArray[np.bool_]

    @classmethod
    def from_observations(
        cls, observations: Sequence[SemanticObservation | None], stamps: Sequence[float], dim: int, n_classes: int
    ) -> ObservationTable:
        n = len(observations)
        table = cls(
            present=np.array([o is not None for o in observations], dtype=bool),
            stamps=np.asarray(stamps, dtype=np.float64).reshape(n),
            texts=["" if o is None else o.text for o in observations],
            embeddings=np.zeros((n, dim), dtype=np.float32),
            has_embedding=np.zeros(n, dtype=bool),
            class_vectors=np.zeros((n, n_classes, 3), dtype=np.float64),
            has_class_vector=np.zeros(n, dtype=bool),
        )
        for i, obs in enumerate(observations):
            if obs is None:
                continue
            if obs.embedding is not None:
                table.embeddings[i] = np.asarray(obs.embedding, dtype=np.float32).reshape(dim)
                table.has_embedding[i] = True
            if obs.class_vector is not None:
                table.class_vectors[i] = np.asarray(obs.class_vector, dtype=np.float64).reshape(n_classes, 3)
                table.has_class_vector[i] = True
        return table

    def __len__(self) -> int:
        return int(self.present.shape[0])

    def observation(self, i: int) -> SemanticObservation | None:
        """The frame's observation as the filter takes it (None where there is none)."""
        if not self.present[i]:
            return None
        return SemanticObservation(
            embedding=self.embeddings[i] if self.has_embedding[i] else None,
            class_vector=self.class_vectors[i] if self.has_class_vector[i] else None,
            text=self.texts[i],
            stamp=float(self.stamps[i]),
        )

    def observations(self) -> list[SemanticObservation | None]:
        return [self.observation(i) for i in range(len(self))]

    def save(self, path: str | Path, key: str) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        data, offsets = pack_strings(self.texts)
        tmp = path.with_name(f".{path.name}.tmp.npz")
        np.savez_compressed(
            tmp,
            meta=np.frombuffer(json.dumps({"format": _FORMAT, "key": key}).encode(), dtype=np.uint8),
            present=self.present,
            stamps=self.stamps,
            texts_utf8=data,
            text_offsets=offsets,
            embeddings=self.embeddings,
            has_embedding=self.has_embedding,
            class_vectors=self.class_vectors,
            has_class_vector=self.has_class_vector,
        )
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path, key: str | None = None) -> ObservationTable:
        """Read a cache file; with ``key`` given, a file made for other inputs is an error."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
            meta = json.loads(arrays["meta"].tobytes().decode())
        except (OSError, ValueError, KeyError) as error:
            raise VlmGlocError(f"unreadable observation cache ({error}); delete it to rebuild", path=path) from None
        if meta.get("format") != _FORMAT or (key is not None and meta.get("key") != key):
            raise VlmGlocError("observation cache was made for other inputs; delete it to rebuild", path=path)
        return cls(
            present=arrays["present"],
            stamps=arrays["stamps"],
            texts=unpack_strings(arrays["texts_utf8"], arrays["text_offsets"]),
            embeddings=arrays["embeddings"],
            has_embedding=arrays["has_embedding"],
            class_vectors=arrays["class_vectors"],
            has_class_vector=arrays["has_class_vector"],
        )

    @staticmethod
    def key_of(path: str | Path) -> str | None:
        """The key stored in a cache file, or None if the file is missing or unreadable."""
        try:
            with np.load(Path(path), allow_pickle=False) as npz:
                return json.loads(npz["meta"].tobytes().decode()).get("key")
        except (OSError, ValueError, KeyError):
            return None
