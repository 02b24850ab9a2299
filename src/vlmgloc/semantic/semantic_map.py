"""The offline semantic map M_text = {(p_i, T_i, e_i)} over a pose grid in free space (Section 4.1).

Pose cells are a regular (x, y) lattice over free space (``grid_spacing_m``) times ``heading_bins``
headings. Cell ``c`` is ``xy_index * heading_bins + heading_bin``. Each cell points into a table of
distinct scene strings and their embeddings (neighbouring cells usually share one), so a query is
scored once per distinct string and gathered to cells: ``similarity`` for thousands of particles is
a table lookup, and ``cell_of`` is pure index arithmetic through a dense (rows, cols) table.

This module is the map itself (lookup, save, load); :mod:`vlmgloc.semantic.build` makes one.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import logging
import math
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import SemanticMapError
from vlmgloc.files import read_mapping
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.semantic.retrieval import FaissStringIndex, canonical_top_k, string_scores
from vlmgloc.semantic.visibility import (
    CameraVisibility,
)

if TYPE_CHECKING:
    pass

log = logging.getLogger(__name__)

__all__ = [
    "pack_strings",
    "unpack_strings",
    "PoseGrid",
    "SemanticMap",
    "FORMAT_VERSION",
    "ARRAYS_FILE",
    "META_FILE",
]

FORMAT_VERSION = 1
ARRAYS_FILE = "arrays.npz"
META_FILE = "meta.json"


@dataclass(eq=False)
class PoseGrid:
    """A lattice of (x, y) points with a dense lookup table, times evenly spaced headings.

    Attributes:
        origin: world (x, y) of lattice point (col 0, row 0).
        spacing: metres between lattice points.
        heading_bins: headings per point; bin ``h`` is centred on ``h * 2 pi / heading_bins`` (wrapped).
        xy_index: (rows, cols) int32: the xy-cell index of each lattice point, -1 where there is no cell.
    """

    origin: tuple[float, float]
    spacing: float
    heading_bins: int
    xy_index: NDArray[np.int32]

    def __post_init__(self) -> None:
        self.origin = (float(self.origin[0]), float(self.origin[1]))
        self.spacing = float(self.spacing)
        self.heading_bins = int(self.heading_bins)
        self.xy_index = np.ascontiguousarray(self.xy_index, dtype=np.int32)
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise SemanticMapError(f"grid spacing must be positive, got {self.spacing}")
        if self.heading_bins < 1:
            raise SemanticMapError(f"heading_bins must be >= 1, got {self.heading_bins}")
        if self.xy_index.ndim != 2:
            raise SemanticMapError(f"xy_index must be a 2D table, got shape {self.xy_index.shape}")
        valid = self.xy_index[self.xy_index >= 0]
        if valid.size and not np.array_equal(np.sort(valid), np.arange(valid.size)):
            raise SemanticMapError("xy_index must number its cells 0..K-1 exactly once each")
        rows, cols = np.nonzero(self.xy_index >= 0)
        order = np.argsort(self.xy_index[rows, cols])
        self._rows, self._cols = rows[order], cols[order]

    @classmethod
    def over_free_space(
        cls, occupancy_map: OccupancyMap, spacing: float, heading_bins: int, clearance_m: float = 0.0
    ) -> PoseGrid:
        """Lattice points at ``spacing`` over the map's extent that fall in free cells (with clearance).

        The first point sits at the occupancy cell centre nearest to half a spacing in from the map's
        corner, so (for spacings that are multiples of the map resolution) every lattice point is a cell
        centre: never on a cell boundary, where a point's cell would be ambiguous.
        """
        h, w = occupancy_map.height, occupancy_map.width
        corners = occupancy_map.cell_to_world(
            np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        )
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        res = occupancy_map.resolution
        origin = lo + (math.floor(0.5 * spacing / res) + 0.5) * res
        n_cols = max(int(math.floor((hi[0] - origin[0]) / spacing)) + 1, 1)
        n_rows = max(int(math.floor((hi[1] - origin[1]) / spacing)) + 1, 1)
        gx, gy = np.meshgrid(origin[0] + spacing * np.arange(n_cols), origin[1] + spacing * np.arange(n_rows))
        xy = np.stack([gx, gy], axis=-1)
        keep = occupancy_map.is_free(xy)
        if clearance_m > 0.0:
            keep &= occupancy_map.distance_at(xy, outside=0.0) >= clearance_m
        xy_index = np.full((n_rows, n_cols), -1, dtype=np.int32)
        xy_index[keep] = np.arange(int(keep.sum()), dtype=np.int32)
        return cls((float(origin[0]), float(origin[1])), spacing, heading_bins, xy_index)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.xy_index.shape[0]), int(self.xy_index.shape[1])

    @property
    def n_xy(self) -> int:
        return int(self._rows.size)

    @property
    def n_cells(self) -> int:
        return self.n_xy * self.heading_bins

    @property
    def headings(self) -> NDArray[np.float64]:
        """(B,) heading-bin centres in [-pi, pi)."""
        theta = 2.0 * np.pi * np.arange(self.heading_bins) / self.heading_bins
        return (theta + np.pi) % (2.0 * np.pi) - np.pi

    @property
    def xy(self) -> NDArray[np.float64]:
        """(K, 2) world positions of the xy cells, in xy-index order."""
        return np.column_stack([self.origin[0] + self.spacing * self._cols, self.origin[1] + self.spacing * self._rows])

    @property
    def lattice_rc(self) -> NDArray[np.int64]:
        """(K, 2) (row, col) of each xy cell in the lattice."""
        return np.column_stack([self._rows, self._cols]).astype(np.int64)

    def poses(self) -> NDArray[np.float64]:
        """(M, 3) pose of every cell, cell ``c = xy * B + h``."""
        xy = np.repeat(self.xy, self.heading_bins, axis=0)
        theta = np.tile(self.headings, self.n_xy)
        return np.column_stack([xy, theta])

    def heading_bin(self, theta: ArrayLike) -> NDArray[np.int64]:
        """Nearest heading bin of angles (any range)."""
        step = 2.0 * np.pi / self.heading_bins
        return np.mod(np.rint(np.asarray(theta, dtype=np.float64) / step).astype(np.int64), self.heading_bins)

    def cell_of(self, poses: ArrayLike) -> NDArray[np.int64]:
        """(N,) cell of each pose (nearest lattice point + nearest heading bin), -1 off the grid."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise SemanticMapError(f"poses must be an (N, 3) array, got shape {poses.shape}")
        col = np.rint((poses[:, 0] - self.origin[0]) / self.spacing)
        row = np.rint((poses[:, 1] - self.origin[1]) / self.spacing)
        n_rows, n_cols = self.xy_index.shape
        inside = (col >= 0) & (col < n_cols) & (row >= 0) & (row < n_rows)  # NaN compares False
        col_i = np.where(inside, col, 0).astype(np.int64)
        row_i = np.where(inside, row, 0).astype(np.int64)
        xy = np.where(inside, self.xy_index[row_i, col_i], -1).astype(np.int64)
        theta = np.where(np.isfinite(poses[:, 2]), poses[:, 2], 0.0)
        return np.where(xy >= 0, xy * self.heading_bins + self.heading_bin(theta), -1)


def pack_strings(strings: list[str]) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Strings as one UTF-8 byte array + offsets, so ``.npz`` files hold text without pickles."""
    encoded = [s.encode("utf-8") for s in strings]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(b) for b in encoded])
    return np.frombuffer(b"".join(encoded), dtype=np.uint8).copy(), offsets


def unpack_strings(data: NDArray[np.uint8], offsets: NDArray[np.int64]) -> list[str]:
    """The inverse of :func:`pack_strings`."""
    raw = data.tobytes()
    return [raw[offsets[i] : offsets[i + 1]].decode("utf-8") for i in range(len(offsets) - 1)]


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
    def save(self, folder: str | Path) -> Path:
        """Write ``arrays.npz`` (no pickles) and ``meta.json`` into ``folder`` as one unit; returns the folder.

        ``meta.json`` records the SHA-256 of the ``arrays.npz`` it belongs to, and :meth:`load`
        checks it: a save killed between the two renames (new arrays, old meta) is refused at load
        instead of loading as a valid but wrong map. Both files are written completely under unique
        temporary names before either is renamed into place.
        """
        import hashlib
        import os
        import tempfile

        from vlmgloc.jsonio import atomic_write_text, dumps_json, replace_keeping_attributes

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        data, offsets = pack_strings(self.strings)
        handle, tmp_name = tempfile.mkstemp(dir=folder, prefix="." + ARRAYS_FILE + ".", suffix=".tmp")
        tmp = Path(tmp_name)
        try:
            with os.fdopen(handle, "wb") as out:
                np.savez_compressed(
                    out,
                    xy_index=self.grid.xy_index,
                    string_index=self.string_index,
                    string_embeddings=self.string_embeddings,
                    class_vectors=self.class_vectors,
                    strings_utf8=data,
                    string_offsets=offsets,
                )
                out.flush()
                os.fsync(out.fileno())
            digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
            grid = json.loads(
                dumps_json(
                    {
                        "origin": list(self.grid.origin),
                        "spacing": self.grid.spacing,
                        "heading_bins": self.grid.heading_bins,
                        "shape": list(self.grid.shape),
                    }
                )
            )
            meta = {
                "format_version": FORMAT_VERSION,
                "arrays_sha256": digest,
                "grid_sha256": _grid_digest(grid),
                "grid": grid,
                "n_cells": self.n_cells,
                "n_strings": len(self.strings),
                "dim": self.dim,
                "class_names": self.class_names,
                "encoder": {
                    "name": self.encoder_name,
                    "fingerprint": self.encoder_fingerprint,
                    "precision": self.encoder_precision,
                },
                "map_hash": self.map_hash,
                "config": self.config,
                "visibility": None if self.visibility is None else self.visibility.to_dict(),
                "landmarks": [lm.to_dict() for lm in self.landmarks],
                "lineage": list(self.lineage),
            }
            meta_text = dumps_json(meta, indent=1)
            replace_keeping_attributes(tmp, folder / ARRAYS_FILE)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        atomic_write_text(folder / META_FILE, meta_text)
        return folder

    @classmethod
    def load(
        cls, folder: str | Path, occupancy_map: OccupancyMap | None = None, encoder_fingerprint: str | None = None
    ) -> SemanticMap:
        """Read a saved map; with ``occupancy_map`` / ``encoder_fingerprint`` given, refuse a mismatch."""
        folder = Path(folder)
        meta_path, arrays_path = folder / META_FILE, folder / ARRAYS_FILE
        for path in (meta_path, arrays_path):
            if not path.is_file():
                dataset = folder.parent if (folder.parent / "dataset.yaml").is_file() else "DATASET"
                raise SemanticMapError(
                    f"no semantic map here ({path.name} is missing): build one with `vlmgloc build-map {dataset}`",
                    path=folder,
                )
        meta = read_mapping(meta_path, SemanticMapError, what=META_FILE)
        if meta.get("format_version") != FORMAT_VERSION:
            raise SemanticMapError(
                f"unsupported semantic map format_version {meta.get('format_version')!r}"
                f" (this vlmgloc reads {FORMAT_VERSION})",
                path=meta_path,
            )
        fingerprint = str(meta.get("encoder", {}).get("fingerprint", ""))
        if encoder_fingerprint is not None and encoder_fingerprint != fingerprint:
            raise SemanticMapError(
                f"semantic map was built with encoder '{fingerprint}', but the encoder in use is "
                f"'{encoder_fingerprint}': rebuild the map (vlmgloc build-map) with this encoder",
                path=folder,
            )
        map_hash = meta.get("map_hash")
        if occupancy_map is not None and map_hash != occupancy_map.content_hash:
            raise SemanticMapError(
                f"semantic map was built for occupancy map {map_hash}, but this occupancy map is "
                f"{occupancy_map.content_hash}"
                + (f" ({occupancy_map.source})" if occupancy_map.source else "")
                + ": rebuild the map (vlmgloc build-map)",
                path=folder,
            )
        expected = meta.get("arrays_sha256")
        if expected is not None:
            import hashlib

            try:
                actual = hashlib.sha256(arrays_path.read_bytes()).hexdigest()
            except OSError as error:
                raise SemanticMapError(f"cannot read {ARRAYS_FILE}: {error}", path=folder) from None
            if actual != expected:
                raise SemanticMapError(
                    f"{ARRAYS_FILE} does not belong to {META_FILE} (content hash differs: an interrupted save or a "
                    "file copied from another map): rebuild the map (vlmgloc build-map)",
                    path=folder,
                )
        _check_grid_digest(meta, folder)
        try:
            with np.load(arrays_path, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
            grid_meta = meta["grid"]
            grid = PoseGrid(
                tuple(grid_meta["origin"]), grid_meta["spacing"], grid_meta["heading_bins"], arrays["xy_index"]
            )
            strings = unpack_strings(arrays["strings_utf8"], arrays["string_offsets"])
            landmarks = [Landmark.from_dict(d) for d in meta.get("landmarks", [])]
            return cls(
                grid=grid,
                string_index=arrays["string_index"],
                strings=strings,
                string_embeddings=arrays["string_embeddings"],
                class_names=list(meta.get("class_names", [])),
                class_vectors=arrays["class_vectors"],
                landmarks=landmarks,
                encoder_name=str(meta.get("encoder", {}).get("name", "")),
                encoder_fingerprint=fingerprint,
                encoder_precision=str(meta.get("encoder", {}).get("precision", "")),
                map_hash=map_hash,
                config=dict(meta.get("config", {})),
                visibility=CameraVisibility.from_dict(meta["visibility"]) if meta.get("visibility") else None,
                lineage=[dict(entry) for entry in meta.get("lineage", [])],
            )
        except SemanticMapError as error:
            raise SemanticMapError(error.message, path=folder) from None
        except (KeyError, ValueError, TypeError, OSError, UnicodeDecodeError, zipfile.BadZipFile) as error:
            raise SemanticMapError(f"corrupt semantic map: {type(error).__name__}: {error}", path=folder) from None


def _grid_digest(grid: Any) -> str:
    """SHA-256 of the grid block of ``meta.json`` (canonical JSON: sorted keys, no spaces)."""
    import hashlib

    return hashlib.sha256(json.dumps(grid, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


_unchecked_grids: set[str] = set()


def _check_grid_digest(meta: dict[str, Any], folder: Path) -> None:
    """Refuse a ``meta.json`` whose grid (origin, spacing, heading bins, shape) is not the one it was saved
    with: the arrays are indexed by that grid, so an edited spacing would load and move every cell.
    A map saved before ``grid_sha256`` existed loads with one warning per folder."""
    expected = meta.get("grid_sha256")
    if expected is None:
        key = str(folder.resolve())
        if key not in _unchecked_grids:
            _unchecked_grids.add(key)
            log.warning(
                "%s: this semantic map has no grid checksum (saved by an older vlmgloc): rebuild it with "
                "build-map to have its grid checked",
                folder,
            )
        return
    if _grid_digest(meta.get("grid")) != expected:
        raise SemanticMapError(
            f"{META_FILE}'s grid (origin, spacing, heading bins, shape) is not the one the map was saved with "
            "(edited by hand?); its cells would be misplaced: rebuild the map (vlmgloc build-map)",
            path=folder,
        )
