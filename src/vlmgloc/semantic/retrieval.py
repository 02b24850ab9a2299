"""Top-K cosine retrieval over the pose cells of a semantic map: numpy, or faiss for huge maps.

Both back ends return the same cells in the same canonical order: score descending, then cell index
ascending (many cells share one scene string, so ties are the rule, not the exception). Scores are
computed once per distinct string and gathered to cells, so the cost is O(U * D + M).

The faiss back end indexes the U distinct string embeddings (``IndexFlatIP``, exact), asks for the
best strings until they cover K cells, and expands them to cells through a CSR table; it never
scores all M cells, which is what matters for maps of millions of cells. ``kind="hnsw"`` indexes them
in a faiss HNSW graph instead: approximate (it may miss some of the best strings; its recall is
measured in ``benchmarks/bench_scale.py``), but a query visits a few thousand strings, not all U.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import MissingDependencyError, SemanticMapError

__all__ = ["canonical_top_k", "string_scores", "FaissStringIndex", "INDEX_KINDS"]


def string_scores(string_embeddings: NDArray[np.float32], query: NDArray[np.floating]) -> NDArray[np.float32]:
    """(U,) cosine of a query against unit (or zero) string embeddings; all zeros for a zero query."""
    q = np.asarray(query, dtype=np.float32).reshape(-1)
    if q.shape[0] != string_embeddings.shape[1]:
        raise SemanticMapError(
            f"query has dimension {q.shape[0]} but the map's embeddings have {string_embeddings.shape[1]}"
        )
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm):
        raise SemanticMapError("query embedding has NaN or infinite values")
    if norm == 0.0:
        return np.zeros(string_embeddings.shape[0], dtype=np.float32)
    return string_embeddings @ (q / norm)


def canonical_top_k(
    scores: NDArray[np.floating],
    k: int,
    candidates: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """The ``k`` best entries by (score desc, index asc) with argpartition (O(n) + O(k log k)).

    Args:
        scores: (n,) scores of the candidates.
        k: how many to return (clipped to n).
        candidates: (n,) the indices the scores belong to (default ``arange(n)``).
    """
    scores = np.asarray(scores, dtype=np.float32)
    n = scores.shape[0]
    idx = np.arange(n, dtype=np.int64) if candidates is None else np.asarray(candidates, dtype=np.int64)
    k = int(min(max(k, 0), n))
    if k == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
    if k < n:
        part = np.argpartition(-scores, k - 1)[:k]
        threshold = scores[part].min()
        # every entry tied with the k-th score competes by index, so the answer does not depend on argpartition
        keep = np.flatnonzero(scores >= threshold)
        scores, idx = scores[keep], idx[keep]
    order = np.lexsort((idx, -scores))[:k]
    return idx[order], scores[order]


INDEX_KINDS = ("exact", "hnsw")
"""Kinds of :class:`FaissStringIndex`: ``exact`` (flat inner product) or ``hnsw`` (approximate graph)."""


class FaissStringIndex:
    """Top-K cells via a faiss inner-product index over the distinct string embeddings.

    ``kind="exact"`` gives the numpy answer; ``kind="hnsw"`` an approximate one from an HNSW graph of
    ``hnsw_m`` links per string, searched with ``ef_search`` candidates (more: slower, higher recall).
    """

    def __init__(
        self,
        string_embeddings: NDArray[np.float32],
        string_index: NDArray[np.integer],
        kind: str = "exact",
        hnsw_m: int = 32,
        ef_search: int = 128,
    ):
        try:
            import faiss
        except ImportError:
            raise MissingDependencyError.for_extra("faiss-cpu", "scale") from None
        if kind not in INDEX_KINDS:
            raise SemanticMapError(f"unknown string index '{kind}' (choose one of {', '.join(INDEX_KINDS)})")
        embeddings = np.ascontiguousarray(string_embeddings, dtype=np.float32)
        if kind == "hnsw":
            self._index: Any = faiss.IndexHNSWFlat(embeddings.shape[1], hnsw_m, faiss.METRIC_INNER_PRODUCT)
            self._index.hnsw.efSearch = ef_search
        else:
            self._index = faiss.IndexFlatIP(embeddings.shape[1])
        self._index.add(embeddings)
        self.n_strings = embeddings.shape[0]
        string_index = np.asarray(string_index, dtype=np.int64)
        self._counts = np.bincount(string_index, minlength=self.n_strings)
        self._cells_by_string = np.argsort(string_index, kind="stable")
        self._starts = np.concatenate([[0], np.cumsum(self._counts)])

    def _best_strings(self, query: NDArray[np.float32], k: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """Enough best strings (with all ties of the last one) to cover ``k`` cells.

        One string more than ``k`` is asked for first, so that a strictly lower last score can show that
        no tie was cut off without a second search (the filter's map-wide best cosine asks for k = 1)."""
        n_ask = min(self.n_strings, max(k, 1) + 1)
        while True:
            scores, ids = self._index.search(query[None, :], n_ask)
            scores, ids = scores[0], ids[0].astype(np.int64)
            valid = ids >= 0
            scores, ids = scores[valid], ids[valid]
            covered = np.cumsum(self._counts[ids])
            if n_ask >= self.n_strings:
                return ids, scores
            reach = np.searchsorted(covered, k)
            if reach < len(ids) and scores[-1] < scores[reach]:
                return ids, scores
            n_ask = min(self.n_strings, 2 * n_ask)

    @staticmethod
    def _unit(query: NDArray[np.floating]) -> NDArray[np.float32]:
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        norm = float(np.linalg.norm(q))
        return q if norm == 0.0 else np.ascontiguousarray(q / norm, dtype=np.float32)

    def best_score(self, query: NDArray[np.floating]) -> float:
        """The score of :meth:`top_k`'s best cell (0.0 when there is none), from a single top-1 search
        when its string has cells (an HNSW search's best is the same for k = 1 as for k = 2)."""
        q_unit = self._unit(query)
        scores, ids = self._index.search(q_unit[None, :], 1)
        if ids[0, 0] >= 0 and self._counts[ids[0, 0]] > 0:
            return float(scores[0, 0])
        _, cell_scores = self.top_k(q_unit, 1)
        return float(cell_scores[0]) if len(cell_scores) else 0.0

    def top_k(self, query: NDArray[np.floating], k: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """(cells, scores) of the ``k`` best cells, canonical order (score desc, cell asc)."""
        q_unit = self._unit(query)
        ids, scores = self._best_strings(q_unit, k)
        counts = self._counts[ids]
        if counts.sum() == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
        starts = self._starts[ids]
        offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        cells = self._cells_by_string[np.repeat(starts, counts) + offsets]
        cell_scores = np.repeat(scores.astype(np.float32), counts)
        return canonical_top_k(cell_scores, k, candidates=cells)
