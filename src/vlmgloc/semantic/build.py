"""Building the semantic map of a dataset's mapping run (Section 4.1): landmarks -> visibility -> strings.

Landmarks fused from the mapping run's VLM answers (:mod:`vlmgloc.semantic.landmarks`), which of them
each pose cell sees (:mod:`vlmgloc.semantic.visibility`), one scene string per distinct visible set
through the shared ``perception.scene.scene_string``, each distinct string encoded once, FCS class
vectors per cell. The result is a :class:`vlmgloc.semantic.semantic_map.SemanticMap`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.data.contract import CameraModel
from vlmgloc.errors import SemanticMapError
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.detections import camera_mount_of
from vlmgloc.semantic.landmarks import Landmark, fuse_detections, mapping_detections, run_indices
from vlmgloc.semantic.pose_grid import PoseGrid
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.semantic.visibility import (
    VisibilityTable,
    resolve_camera_visibility,
    visible_landmarks,
)

if TYPE_CHECKING:
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.encoder import TextEncoder

log = logging.getLogger(__name__)

__all__ = [
    "CellScenes",
    "cell_scenes",
    "class_vectors_of",
    "encode_unique",
    "semantic_map_from_landmarks",
    "build_semantic_map",
]

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(values: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """A fixed 64-bit mixing function (splitmix64 finalizer): stable hashes of landmark ids."""
    with np.errstate(over="ignore"):
        z = values.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


@dataclass
class CellScenes:
    """Scene strings of all cells: ``strings[string_index[c]]`` is cell c's string ("" at index 0)."""

    string_index: NDArray[np.int32]
    strings: list[str]
    n_keys: int


def cell_scenes(
    table: VisibilityTable, n_cells: int, landmarks: list[Landmark], include_perm_tags: bool, max_items: int | None
) -> CellScenes:
    """Each cell's scene string, ``perception.scene.scene_string`` of its kept landmarks, built once per distinct set.

    The nearest ``max_items`` landmarks of a cell are kept (ties by label), then cells with the same kept
    set share one string, which is made from one representative cell. Identical strings of different
    sets are merged as well. A scene string is its items' ``item_string`` in ``item_order_key`` order
    joined by ``ITEM_SEPARATOR`` (bearing and depth choose the kept items, here by the table, and
    leave no mark in the text), so each landmark's item string and rank are made once and every
    representative's string is one join of them in rank order.
    """
    from vlmgloc.perception.scene import ITEM_SEPARATOR, SceneItem, item_order_key, item_string, normalize_item_text

    n_entries = len(table)
    if n_entries == 0:
        return CellScenes(np.zeros(n_cells, dtype=np.int32), [""], 0)
    label_rank = _label_rank(landmarks)
    keep_order = np.lexsort((label_rank[table.landmark], table.distance, table.cell))
    cell = table.cell[keep_order]
    starts = np.searchsorted(cell, cell, side="left")
    rank = np.arange(n_entries) - starts
    kept = keep_order if max_items is None else keep_order[rank < max_items]
    cell = table.cell[kept]
    token = table.landmark[kept].astype(np.uint64)
    h1 = _splitmix64(token)
    h2 = _splitmix64(token ^ np.uint64(0x5DEECE66D))
    first = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    keys = np.zeros((n_cells, 2), dtype=np.uint64)
    keys[cell[first], 0] = np.add.reduceat(h1, first)
    keys[cell[first], 1] = np.add.reduceat(h2, first)
    occupied = np.zeros(n_cells, dtype=bool)
    occupied[cell[first]] = True
    unique_keys, representative, key_index = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    key_index = key_index.ravel()
    # the kept entries of each occupied key's representative cell, items with an empty text left out
    items = [SceneItem(normalize_item_text(lm.label), lm.perm) for lm in landmarks]
    texts = np.array([item_string(item, include_perm_tags) for item in items], dtype=object)
    order = sorted(range(len(items)), key=lambda i: item_order_key(items[i]))
    text_rank = np.empty(len(items), dtype=np.int64)
    text_rank[order] = np.arange(len(items))
    has_text = np.array([bool(item.text) for item in items], dtype=bool)
    keyed = np.flatnonzero(occupied[representative])
    group = np.searchsorted(cell[first], representative[keyed])  # the representative's run of entries
    group_start, group_size = first[group], np.diff(np.r_[first, cell.shape[0]])[group]
    entry = run_indices(group_start, group_size)
    owner = np.repeat(np.arange(keyed.size), group_size)
    landmark = table.landmark[kept[entry]]
    shown = has_text[landmark]
    owner, landmark = owner[shown], landmark[shown]
    by_text = np.lexsort((text_rank[landmark], owner))
    owner, landmark = owner[by_text], landmark[by_text]
    bounds = np.searchsorted(owner, np.arange(keyed.size + 1))
    pieces = texts[landmark].tolist()
    string_of_key = np.zeros(unique_keys.shape[0], dtype=np.int32)
    strings: list[str] = [""]
    seen: dict[str, int] = {"": 0}
    for k, lo, hi in zip(keyed.tolist(), bounds[:-1].tolist(), bounds[1:].tolist()):
        text = ITEM_SEPARATOR.join(pieces[lo:hi])
        index = seen.get(text)
        if index is None:
            index = seen[text] = len(strings)
            strings.append(text)
        string_of_key[k] = index
    string_index = np.where(occupied, string_of_key[key_index], 0).astype(np.int32)
    return CellScenes(string_index, strings, int(unique_keys.shape[0]))


def _label_rank(landmarks: list[Landmark]) -> NDArray[np.int64]:
    """Rank of each landmark by (case-folded label, label, perm): the scene-string tie order."""
    order = sorted(
        range(len(landmarks)),
        key=lambda i: (landmarks[i].label.casefold(), landmarks[i].label, landmarks[i].perm or "", i),
    )
    rank = np.empty(len(landmarks), dtype=np.int64)
    rank[order] = np.arange(len(landmarks))
    return rank


def class_vectors_of(
    table: VisibilityTable, n_cells: int, landmarks: list[Landmark], class_names: list[str]
) -> NDArray[np.float32]:
    """(M, C, 3) per cell and class: count, mean distance (m), mean relative bearing (rad); 0 where count is 0."""
    n_classes = len(class_names)
    out = np.zeros((n_cells, n_classes, 3), dtype=np.float32)
    if n_classes == 0 or len(table) == 0:
        return out
    code = {name: i for i, name in enumerate(class_names)}
    landmark_class = np.array([code.get(lm.cls, -1) if lm.cls is not None else -1 for lm in landmarks], dtype=np.int64)
    cls = landmark_class[table.landmark]
    known = cls >= 0
    flat = table.cell[known] * n_classes + cls[known]
    size = n_cells * n_classes
    count = np.bincount(flat, minlength=size).astype(np.float64)
    dist = np.bincount(flat, weights=table.distance[known], minlength=size).astype(np.float64)
    bear = np.bincount(flat, weights=table.bearing[known], minlength=size).astype(np.float64)
    nonzero = count > 0
    dist[nonzero] /= count[nonzero]
    bear[nonzero] /= count[nonzero]
    out[..., 0] = count.reshape(n_cells, n_classes)
    out[..., 1] = dist.reshape(n_cells, n_classes)
    out[..., 2] = bear.reshape(n_cells, n_classes)
    return out


def encode_unique(
    strings: list[str], encoder: TextEncoder, batch_size: int = 256, progress: bool = True
) -> NDArray[np.float32]:
    """Embeddings of distinct strings, encoded shortest first in batches (less padding), with a progress bar."""
    if not strings:
        return np.zeros((0, getattr(encoder, "dim", 384)), dtype=np.float32)
    order = sorted((i for i, t in enumerate(strings) if t), key=lambda i: (len(strings[i]), i))
    dim = int(getattr(encoder, "dim", 384))
    out = np.zeros((len(strings), dim), dtype=np.float32)
    if not order:
        return out
    chunks = [order[i : i + batch_size] for i in range(0, len(order), batch_size)]
    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        columns = (TextColumn("encoding scene strings"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        with Progress(*columns, transient=True) as bar:
            task = bar.add_task("encode", total=len(order))
            for chunk in chunks:
                out[chunk] = encoder.encode([strings[i] for i in chunk])
                bar.advance(task, len(chunk))
    else:
        for chunk in chunks:
            out[chunk] = encoder.encode([strings[i] for i in chunk])
    return out


def semantic_map_from_landmarks(
    occupancy_map: OccupancyMap,
    landmarks: list[Landmark],
    config: Config,
    encoder: TextEncoder,
    domain: str | None = None,
    progress: bool = True,
    grid: PoseGrid | None = None,
    camera: CameraModel | None = None,
    camera_mount: tuple[float, float, float] | None = None,
) -> SemanticMap:
    """The semantic map of known landmarks: pose grid, FOV raycast, scene strings, embeddings, class vectors.

    Visibility uses ``camera``'s field of view and range (the dataset's camera model) unless the config
    sets ``semantic_map.fov_deg`` / ``max_range_m`` explicitly (:func:`resolve_camera_visibility`).
    ``camera_mount`` (the dataset's ``extrinsics.camera`` as ``(x, y, yaw)``) places the camera on the robot
    for the visibility test; None means at the pose, looking along its heading.
    """
    from vlmgloc.perception.classes import class_vocabulary

    cfg = config.semantic_map
    domain = domain or config.domain
    visibility = resolve_camera_visibility(cfg, camera)
    started = time.perf_counter()
    if grid is None:
        grid = PoseGrid.over_free_space(occupancy_map, cfg.grid_spacing_m, cfg.heading_bins, cfg.clearance_m)
    if grid.n_xy == 0:
        raise SemanticMapError(
            "the occupancy map has no free lattice point for the pose grid", path=occupancy_map.source
        )
    landmarks_xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64).reshape(-1, 2)
    table = visible_landmarks(
        grid.xy,
        grid.heading_bins,
        landmarks_xy,
        occupancy_map,
        visibility.fov_deg,
        visibility.max_range_m,
        mount=camera_mount,
    )
    p = config.perception
    scenes = cell_scenes(table, grid.n_cells, landmarks, p.include_perm_tags, p.max_scene_items)
    raycast_s = time.perf_counter() - started
    embeddings = encode_unique(
        scenes.strings, encoder, batch_size=max(config.encoder.batch_size, 256), progress=progress
    )
    class_names = class_vocabulary(domain)
    vectors = class_vectors_of(table, grid.n_cells, landmarks, class_names)
    log.info(
        "semantic map: %d cells, %d landmarks, %d visible entries, %d distinct strings, camera %.1f deg / "
        "%.1f m (%s) (%.1f s visibility + strings, %.1f s total)",
        grid.n_cells,
        len(landmarks),
        len(table),
        len(scenes.strings) - 1,
        visibility.fov_deg,
        visibility.max_range_m,
        visibility.fov_source,
        raycast_s,
        time.perf_counter() - started,
    )
    return SemanticMap(
        grid=grid,
        string_index=scenes.string_index,
        strings=scenes.strings,
        string_embeddings=embeddings,
        class_names=class_names,
        class_vectors=vectors,
        landmarks=list(landmarks),
        encoder_name=encoder.name,
        encoder_fingerprint=encoder.fingerprint,
        encoder_precision=getattr(encoder, "precision", "fp32"),
        map_hash=occupancy_map.content_hash,
        config=config.to_dict(),
        visibility=visibility,
    )


def build_semantic_map(dataset: Dataset, config: Config, encoder: TextEncoder, progress: bool = True) -> SemanticMap:
    """Landmarks from the dataset's mapping sequences, then :func:`semantic_map_from_landmarks`; the map
    keeps the mapping frames' camera poses (``mapping_viewpoints``, what ``update-map`` needs of the run)."""
    detections = mapping_detections(dataset, config.perception, config.semantic_map, progress=progress)
    landmarks = fuse_detections(detections, config.semantic_map)
    if not landmarks:
        raise SemanticMapError(
            f"no landmark was seen in >= {config.semantic_map.min_observations} mapping frames "
            "(annotations with boxes, ranges and gt poses are needed)",
            path=dataset.root,
        )
    semantic_map = semantic_map_from_landmarks(
        dataset.map,
        landmarks,
        config,
        encoder,
        dataset.domain,
        progress,
        camera=dataset.camera,
        camera_mount=camera_mount_of(dataset),
    )
    semantic_map.mapping_viewpoints = detections.viewpoints
    return semantic_map
