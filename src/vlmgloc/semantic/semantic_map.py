"""The offline semantic map M_text = {(p_i, T_i, e_i)} over a pose grid in free space (Section 4.1).

Pose cells are a regular (x, y) lattice over free space (``grid_spacing_m``) times ``heading_bins``
headings. Cell ``c`` is ``xy_index * heading_bins + heading_bin``. Each cell points into a table of
distinct scene strings and their embeddings (neighbouring cells usually share one), so a query is
scored once per distinct string and gathered to cells: ``similarity`` for thousands of particles is
a table lookup, and ``cell_of`` is pure index arithmetic through a dense (rows, cols) table
(:mod:`vlmgloc.semantic.pose_grid`).

This module is the map itself (lookup); :mod:`vlmgloc.semantic.semantic_map_io` saves and loads it,
:mod:`vlmgloc.semantic.build` makes one.
"""

from __future__ import annotations

import copy
import importlib.util
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import SemanticMapError
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.semantic.pose_grid import PoseGrid
from vlmgloc.semantic.retrieval import FaissStringIndex, canonical_top_k, string_scores
from vlmgloc.semantic.visibility import CameraVisibility

log = logging.getLogger(__name__)

__all__ = ["SemanticMap"]


@dataclass(eq=False)
class SemanticMap:
    """Pose cells, their scene strings and embeddings, and the FCS-MCL class vectors.

    Attributes:
        grid: the pose grid (cells ``M = grid.n_cells``).
        string_index: (M,) index of each cell's scene string.
        strings: the U distinct scene strings ("" = nothing visible).
        string_embeddings: (U, D) float32 unit rows (the row of "" is zero).
        class_names: C fixed classes of the FCS-MCL vectors.
        class_vectors: (M, C, 3) float32 per class (count, mean distance m, mean relative bearing rad);
            empty (the default): all zeros.
        landmarks: the fused landmarks the map was built from.
        encoder_name, encoder_fingerprint: the encoder that made the embeddings.
        encoder_precision: the arithmetic it ran in (``fp32``/``bf16``/``fp16``; "" for maps saved before).
        map_hash: ``content_hash`` of the occupancy map the cells were raycast in.
        config: the resolved configuration used to build it (JSON-safe dict).
        lineage: one JSON-safe record per ``update-map`` that made this map from its parent (parent
            checksum, update sequences, time); empty for a map built by ``build-map``.
        mapping_viewpoints: (F, 3) camera poses of the mapping run's annotated frames, where each
            landmark could have been sighted from (``update-map`` judges a run's misses against the
            mapping run's sighting rates); None for a map saved without them.
    """

    grid: PoseGrid
    string_index: NDArray[np.int32]
    strings: list[str]
    string_embeddings: NDArray[np.float32]
    class_names: list[str] = field(default_factory=list)
    class_vectors: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 0, 3), dtype=np.float32))
    landmarks: list[Landmark] = field(default_factory=list)
    encoder_name: str = ""
    encoder_fingerprint: str = ""
    encoder_precision: str = ""
    map_hash: str | None = None
    config: dict[str, Any] = field(default_factory=dict)
    visibility: CameraVisibility | None = None
    lineage: list[dict[str, Any]] = field(default_factory=list)
    mapping_viewpoints: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        m = self.grid.n_cells
        self.string_index = np.ascontiguousarray(self.string_index, dtype=np.int32).reshape(-1)
        self.strings = [str(s) for s in self.strings]
        emb = np.asarray(self.string_embeddings, dtype=np.float32)
        if emb.ndim != 2 or emb.shape[0] != len(self.strings):
            raise SemanticMapError(f"string_embeddings must be ({len(self.strings)}, D), got shape {emb.shape}")
        if not np.all(np.isfinite(emb)):
            raise SemanticMapError("string_embeddings hold NaN or infinite values")
        norms = np.linalg.norm(emb, axis=1, keepdims=True)
        if not np.all((norms == 0) | (np.abs(norms - 1.0) <= 1e-5)):
            emb = np.divide(emb, norms, out=np.zeros_like(emb), where=norms > 0)
        self.string_embeddings = np.ascontiguousarray(emb)
        for i, text in enumerate(self.strings):
            if text == "" and norms[i, 0] > 0:
                raise SemanticMapError(f"the embedding of the empty scene string (row {i}) must be zero")
        if self.string_index.shape[0] != m:
            raise SemanticMapError(f"string_index has {self.string_index.shape[0]} entries for {m} pose cells")
        if m and (self.string_index.min() < 0 or self.string_index.max() >= len(self.strings)):
            raise SemanticMapError("string_index points outside the string table")
        self.class_names = [str(c) for c in self.class_names]
        if self.mapping_viewpoints is not None:
            self.mapping_viewpoints = np.asarray(self.mapping_viewpoints, dtype=np.float64).reshape(-1, 3)
        self.class_vectors = np.ascontiguousarray(self.class_vectors, dtype=np.float32)
        if self.class_vectors.size == 0:
            self.class_vectors = np.zeros((m, len(self.class_names), 3), dtype=np.float32)
        if self.class_vectors.shape != (m, len(self.class_names), 3):
            raise SemanticMapError(
                f"class_vectors must have shape ({m}, {len(self.class_names)}, 3), got {self.class_vectors.shape}"
            )
        self._poses: NDArray[np.float64] | None = None
        self._indexes: dict[tuple[str, int], FaissStringIndex] = {}
        self.retrieval = "exact"
        self.ef_search = 128
        self._last_query: NDArray[np.float32] | None = None
        self._last_scores: NDArray[np.float32] | None = None
        self._strings_in_use: NDArray[np.int32] | None = None

    # ----------------------------------------------------------------- shape
    @property
    def n_cells(self) -> int:
        return self.grid.n_cells

    @property
    def dim(self) -> int:
        return int(self.string_embeddings.shape[1])

    @property
    def poses(self) -> NDArray[np.float64]:
        """(M, 3) cell poses."""
        if self._poses is None:
            self._poses = self.grid.poses()
        return self._poses

    # ----------------------------------------------------------------- lookup
    def cell_of(self, poses: ArrayLike) -> NDArray[np.int64]:
        """(N,) cell of each continuous pose (nearest lattice point + heading bin), -1 outside."""
        return self.grid.cell_of(poses)

    def embedding_at(self, poses: ArrayLike) -> NDArray[np.float32]:
        """E_M(x): (N, D) embedding of the cell of each pose; zero rows outside the grid."""
        cells = self.cell_of(poses)
        out = np.zeros((cells.shape[0], self.dim), dtype=np.float32)
        inside = cells >= 0
        out[inside] = self.string_embeddings[self.string_index[cells[inside]]]
        return out

    def string_scores(self, query: ArrayLike) -> NDArray[np.float32]:
        """(U,) cosine of a query embedding against each distinct string (0 for "" and a zero query).

        The last query's scores are kept: a filter step asks for the same query several times
        (proposal, weights), and the (U, D) product is the only non-trivial cost.
        """
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        if self._last_query is not None and self._last_scores is not None and np.array_equal(q, self._last_query):
            return self._last_scores
        scores = string_scores(self.string_embeddings, q)
        scores.setflags(write=False)
        self._last_query, self._last_scores = q.copy(), scores
        return scores

    def similarity(self, query: ArrayLike, poses: ArrayLike) -> NDArray[np.float32]:
        """(N,) cosine between a query embedding and E_M at each pose; 0 outside or where nothing is visible.

        With ``retrieval == "hnsw"`` only the strings at the poses are scored (the same cosines, without
        the scan of every string that an exact map shares with its top-K query)."""
        cells = self.cell_of(poses)
        inside = cells >= 0
        strings = self.string_index[np.where(inside, cells, 0)]
        if self.retrieval == "hnsw":
            q = np.asarray(query, dtype=np.float32).reshape(-1)
            needed, local = np.unique(strings, return_inverse=True)
            per_needed = string_scores(self.string_embeddings[needed], q)
            return np.where(inside, per_needed[local.ravel()], np.float32(0.0))
        return np.where(inside, self.string_scores(query)[strings], np.float32(0.0))

    def scores(self, query: ArrayLike) -> NDArray[np.float32]:
        """(M,) cosine of a query against every cell."""
        return self.string_scores(query)[self.string_index]

    def top_k(
        self, query: ArrayLike, k: int, backend: str | None = None
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """The ``k`` most similar cells: (cell indices, cosines), score descending then index ascending.

        ``backend``: ``numpy`` (scan every string), ``faiss`` (an exact faiss index over the distinct
        strings: the same answer), ``hnsw`` (an approximate faiss HNSW graph, :attr:`ef_search`
        candidates per query); default: ``hnsw`` when :attr:`retrieval` is ``hnsw``, else ``numpy``.
        """
        backend = backend or ("hnsw" if self.retrieval == "hnsw" else "numpy")
        if backend == "numpy":
            return canonical_top_k(self.scores(query), k)
        if backend in ("faiss", "hnsw"):
            kind = "exact" if backend == "faiss" else "hnsw"
            return self.string_index_of(kind).top_k(self._index_query(query), k)
        raise SemanticMapError(f"unknown retrieval backend '{backend}' (choose numpy, faiss or hnsw)")

    def best_score(self, query: ArrayLike) -> float:
        """The highest cosine of a query over all cells (0.0 for a map without cells): ``top_k(query,
        1)``'s score without the cells (the recovery monitor's reference, once per semantic frame)."""
        if self.retrieval == "hnsw":
            return self.string_index_of("hnsw").best_score(self._index_query(query))
        if self.string_index.shape[0] == 0:
            return 0.0
        if self._strings_in_use is None:
            self._strings_in_use = np.unique(self.string_index)
        return float(self.string_scores(query)[self._strings_in_use].max())

    def _index_query(self, query: ArrayLike) -> NDArray[np.float32]:
        """A query as the faiss indexes take it: a float32 vector of the map's dimension (else an error)."""
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        if q.shape[0] != self.dim:
            raise SemanticMapError(f"query has dimension {q.shape[0]} but the map's embeddings have {self.dim}")
        return q

    def string_index_of(self, kind: str) -> FaissStringIndex:
        """The faiss index of this map's strings of ``kind`` (exact / hnsw), built on first use and kept
        (views made by :meth:`with_retrieval` share it)."""
        key = (kind, self.ef_search if kind == "hnsw" else 0)
        if key not in self._indexes:
            started = time.perf_counter()
            self._indexes[key] = FaissStringIndex(
                self.string_embeddings, self.string_index, kind=kind, ef_search=self.ef_search
            )
            log.info("indexed %d strings (%s) in %.1f s", len(self.strings), kind, time.perf_counter() - started)
        return self._indexes[key]

    def with_retrieval(self, retrieval: str, min_strings: int = 0, ef_search: int = 128) -> SemanticMap:
        """This map (arrays and indexes shared, nothing copied) with the filter's queries answered by ``retrieval``.

        ``exact``: every query scans all distinct strings (the numpy answer). ``hnsw``: the top-K
        proposal from an approximate HNSW index and the particle weights from the particles' own
        strings, so no step scans the whole map (the index is built here, once per map: the filter's
        start pays for it, not its first step). ``auto``: ``hnsw`` for a map of at least
        ``min_strings`` distinct strings, else ``exact``.
        """
        if retrieval not in ("auto", "exact", "hnsw"):
            raise SemanticMapError(f"unknown retrieval '{retrieval}' (choose auto, exact or hnsw)")
        if retrieval == "auto":
            retrieval = "hnsw" if len(self.strings) >= min_strings else "exact"
            if retrieval == "hnsw" and importlib.util.find_spec("faiss") is None:
                log.warning("%d map strings but no faiss (pip install faiss-cpu): exact retrieval", len(self.strings))
                retrieval = "exact"
        if retrieval == self.retrieval and (retrieval == "exact" or ef_search == self.ef_search):
            return self
        view = copy.copy(self)
        view.retrieval, view.ef_search = retrieval, ef_search
        view._last_query, view._last_scores = None, None
        if retrieval == "hnsw":
            view.string_index_of("hnsw")  # built now, not in the first filter step (no faiss: raised here)
        return view

    def xy_max_scores(self, query: ArrayLike) -> NDArray[np.float32]:
        """(rows, cols) best cosine over headings at each lattice point (NaN where there is no cell): Figure 4."""
        per_cell = self.scores(query).reshape(self.grid.n_xy, self.grid.heading_bins).max(axis=1)
        out = np.full(self.grid.shape, np.nan, dtype=np.float32)
        rc = self.grid.lattice_rc
        out[rc[:, 0], rc[:, 1]] = per_cell
        return out

    def class_vectors_at(self, poses: ArrayLike) -> NDArray[np.float32]:
        """(N, C, 3) class vectors of the cell of each pose; zeros outside the grid."""
        cells = self.cell_of(poses)
        out = np.zeros((cells.shape[0],) + self.class_vectors.shape[1:], dtype=np.float32)
        inside = cells >= 0
        out[inside] = self.class_vectors[cells[inside]]
        return out

    # ----------------------------------------------------------------- persistence
    def save(self, folder: str | Path, reuse_arrays: Path | None = None) -> Path:
        """Write the map into ``folder`` as one unit (:func:`~vlmgloc.semantic.semantic_map_io.write_semantic_map`,
        which copies ``reuse_arrays`` when it holds exactly this map's arrays); returns the folder."""
        from vlmgloc.semantic.semantic_map_io import write_semantic_map

        return write_semantic_map(self, folder, reuse_arrays)

    @classmethod
    def load(
        cls, folder: str | Path, occupancy_map: OccupancyMap | None = None, encoder_fingerprint: str | None = None
    ) -> SemanticMap:
        """Read a saved map; with ``occupancy_map`` / ``encoder_fingerprint`` given, refuse a mismatch
        (:func:`~vlmgloc.semantic.semantic_map_io.read_semantic_map`)."""
        from vlmgloc.semantic.semantic_map_io import read_semantic_map

        return read_semantic_map(folder, occupancy_map, encoder_fingerprint)
