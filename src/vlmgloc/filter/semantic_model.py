"""Semantic likelihoods: VLM-GLoc's text-embedding cosine and FCS-MCL's fixed-class vectors.

Both take a query and all particle poses and return (N,) log likelihoods in one call.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.config import FcsConfig
from vlmgloc.errors import LocalizationError
from vlmgloc.geometry import angle_diff

__all__ = ["SemanticMapLike", "SemanticQuery", "class_vector_log_likelihood"]


class SemanticMapLike(Protocol):
    """What the filter needs of ``vlmgloc.semantic.SemanticMap``."""

    @property
    def poses(self) -> NDArray[np.float64]:
        """(M, 3) pose of every map cell."""
        ...

    @property
    def class_names(self) -> list[str]:
        """The FCS-MCL class vocabulary of ``class_vectors_at``."""
        ...

    def similarity(self, query: ArrayLike, poses: ArrayLike) -> NDArray[np.float32]: ...

    def top_k(self, query: ArrayLike, k: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]: ...

    def class_vectors_at(self, poses: ArrayLike) -> NDArray[np.float32]: ...


class SemanticQuery:
    """One query embedding against one semantic map, with the map-wide best cosine cached.

    ``log_likelihood`` is ``alpha * tau * cos(e_t, E_M(x))`` (the paper's L_sem^alpha in log space).
    """

    def __init__(self, semantic_map: SemanticMapLike, embedding: NDArray[np.float32]):
        embedding = np.asarray(embedding, dtype=np.float32).reshape(-1)
        dim = getattr(semantic_map, "dim", embedding.shape[0])
        if embedding.shape[0] != dim:
            raise LocalizationError(f"query embedding has dimension {embedding.shape[0]}, the semantic map {dim}")
        self.map = semantic_map
        self.embedding = embedding
        self._best: float | None = None

    @property
    def best_score(self) -> float:
        """The highest cosine of the query over all map cells (the recovery monitor's reference)."""
        if self._best is None:
            best_score = getattr(self.map, "best_score", None)
            if best_score is not None:
                self._best = float(best_score(self.embedding))
            else:
                _, scores = self.map.top_k(self.embedding, 1)
                self._best = float(scores[0]) if len(scores) else 0.0
        return self._best

    def cosine(self, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N,) cosine between the query and the map embedding at each pose (0 off the grid)."""
        return np.asarray(self.map.similarity(self.embedding, poses), dtype=np.float64)

    def log_likelihood(self, poses: NDArray[np.float64], temperature: float, alpha: float = 1.0) -> NDArray[np.float64]:
        return (alpha * temperature) * self.cosine(poses)


def class_vector_log_likelihood(
    query: NDArray[np.float64], map_vectors: NDArray[np.floating[Any]], config: FcsConfig
) -> NDArray[np.float64]:
    """FCS-MCL log likelihood of a query class vector against the map's vectors at N poses.

    Args:
        query: (C, 3) per class (count, mean distance m or NaN when no depth, mean relative angle).
        map_vectors: (N, C, 3) the same at each particle (``SemanticMap.class_vectors_at``).
        config: sigmas, presence penalty and the overall exponent ``weight``.

    ``log L = weight * sum_c [ -(n_q - k n_m)^2 / (2 s_n^2)
                               - [both present] ((d_q - d_m)^2 / (2 s_d^2) + wrap(a_q - a_m)^2 / (2 s_a^2))
                               - [exactly one present] presence_penalty ]``
    where distance terms are skipped for classes whose query distance is unknown, and ``k`` is
    ``count_scale``: a query reports a share of what the map's view holds (a map cell counts every landmark
    in the cone, the detector keeps its top crops and misses some), so raw counts would favour cells that
    see little over the true one.
    """
    query = np.asarray(query, dtype=np.float64)
    map_vectors = np.asarray(map_vectors, dtype=np.float64)
    if query.ndim != 2 or query.shape[1] != 3 or map_vectors.shape[1:] != query.shape:
        raise LocalizationError(f"class vector shapes do not match: query {query.shape}, map {map_vectors.shape}")
    q_count, m_count = query[:, 0], map_vectors[:, :, 0]
    q_here, m_here = q_count > 0, m_count > 0
    both = q_here & m_here
    log_l = -((config.count_scale * m_count - q_count) ** 2).sum(axis=1) / (2.0 * config.sigma_count**2)
    log_l -= config.presence_penalty * (q_here ^ m_here).sum(axis=1)
    known_distance = both & np.isfinite(query[:, 1])
    d_err = np.where(known_distance, map_vectors[:, :, 1] - np.nan_to_num(query[:, 1]), 0.0)
    log_l -= (d_err**2).sum(axis=1) / (2.0 * config.sigma_distance_m**2)
    a_err = np.where(both, angle_diff(map_vectors[:, :, 2], query[:, 2]), 0.0)
    log_l -= (a_err**2).sum(axis=1) / (2.0 * config.sigma_angle_rad**2)
    return config.weight * log_l
