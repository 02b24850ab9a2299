"""Training data from a dataset's mapping run: per-frame scene items, query sets, negative pools, mined triplets.

The mining logic itself (pairs, augmentation, hard negatives) lives in :mod:`vlmgloc.semantic.triplets`."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain
from vlmgloc.config import Config
from vlmgloc.errors import AnnotationError, ConfigError
from vlmgloc.perception.scene import parse_scene_string
from vlmgloc.semantic.triplets import (
    AugmentPlan,
    BlockSplit,
    FrameScenes,
    RenderStyle,
    ScenePool,
    Triplet,
    build_pairs,
    class_matrix,
    mine_negatives,
    sample_pairs,
    split_blocks,
)

if TYPE_CHECKING:
    from vlmgloc.data import Dataset
    from vlmgloc.data.dataset import Sequence as DatasetSequence
    from vlmgloc.perception.scene import SceneItem
    from vlmgloc.semantic.encoder import TextEncoder
    from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = [
    "render_style",
    "QuerySet",
    "frame_scenes",
    "query_set",
    "scene_pool",
    "TripletData",
    "prepare_triplets",
]


def _class_function(domain: str) -> Callable[[str], str | None]:
    from vlmgloc.perception.classes import grocery_category_of, lab_class_of

    return lab_class_of if domain == Domain.LAB else grocery_category_of


def render_style(config: Config) -> RenderStyle:
    p = config.perception
    return RenderStyle(p.include_perm_tags, p.max_scene_items)


def frame_scenes(
    sequence: DatasetSequence,
    dataset: Dataset,
    config: Config,
    semantic_map: SemanticMap,
    first_index: int = 0,
    skipped: Counter[str] | None = None,
) -> list[FrameScenes]:
    """Items of every VLM pass of each frame with a ``gt`` pose, and its cell's map string.

    Passes go through the same ``filter_annotation`` + ``scene_items`` as map building and live
    queries. A pass that does not parse is skipped (counted in ``skipped``), never fatal.
    """
    from vlmgloc.perception.filtering import filter_annotation
    from vlmgloc.perception.parsing import annotation_from_dict
    from vlmgloc.perception.scene import scene_items

    skipped = Counter() if skipped is None else skipped
    out: list[FrameScenes] = []
    rows: list[tuple[int, tuple[float, float, float], tuple[tuple[SceneItem, ...], ...]]] = []
    for number, frame in enumerate(sequence.frames(), start=first_index):
        answers = [a for a in [frame.annotation, *(frame.extra_annotations or [])] if a is not None]
        if not answers:
            continue
        if frame.gt is None:
            skipped["frame without gt pose"] += 1
            continue
        passes: list[tuple[SceneItem, ...]] = []
        for data in answers:
            try:
                annotation = filter_annotation(annotation_from_dict(data, dataset.domain), config.perception)
            except AnnotationError as error:
                skipped[f"bad annotation ({error})"] += 1
                continue
            passes.append(tuple(scene_items(annotation, config.perception, dataset.camera)))
        if passes:
            x, y, theta = (float(v) for v in frame.gt)
            rows.append((number, (x, y, theta), tuple(passes)))
    if not rows:
        return out
    cells = semantic_map.cell_of(np.array([r[1] for r in rows], dtype=np.float64))
    strings, index = semantic_map.strings, semantic_map.string_index
    for (number, pose, frame_passes), cell in zip(rows, cells.tolist()):
        map_text = strings[index[cell]] if cell >= 0 else ""
        out.append(FrameScenes(number, pose, int(cell), frame_passes, map_text))
    return out


@dataclass
class QuerySet:
    """Query-style VLM strings with their true poses (one per non-empty pass)."""

    texts: list[str]
    poses: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.texts)


def query_set(
    frames: Sequence[FrameScenes], style: RenderStyle, max_queries: int, rng: np.random.Generator
) -> QuerySet:
    """Every non-empty pass string of ``frames``; at most ``max_queries`` drawn without replacement."""
    texts, poses = [], []
    for frame in frames:
        for items in frame.passes:
            text = style.text(items)
            if text:
                texts.append(text)
                poses.append(frame.pose)
    if len(texts) > max_queries:
        keep = np.sort(rng.choice(len(texts), size=max_queries, replace=False)).tolist()
        texts, poses = [texts[i] for i in keep], [poses[i] for i in keep]
    return QuerySet(texts, np.array(poses, dtype=np.float64).reshape(-1, 3))


def scene_pool(
    texts: Sequence[str],
    embeddings: NDArray[np.floating],
    location_xy: NDArray[np.floating],
    location_text: NDArray[np.integer],
    split: BlockSplit,
    class_of: Callable[[str], str | None],
    vocabulary: Sequence[str],
) -> ScenePool:
    """A negative pool over distinct texts; classes read back from each text's items, held-out places marked."""
    classes = [frozenset(c for c in (class_of(item.text) for item in parse_scene_string(t)) if c) for t in texts]
    xy = np.asarray(location_xy, dtype=np.float64).reshape(-1, 2)
    return ScenePool(
        list(texts),
        np.asarray(embeddings, dtype=np.float32),
        class_matrix(classes, vocabulary),
        xy,
        np.asarray(location_text, dtype=np.int64),
        ~split.is_heldout(xy),
    )


@dataclass
class TripletData:
    """Everything mined from a mapping run for one training."""

    triplets: list[Triplet]
    split: BlockSplit
    train_frames: list[FrameScenes]
    heldout_frames: list[FrameScenes]
    n_pairs: int
    stats: dict[str, Any] = field(default_factory=dict)


def _distinct(texts: Sequence[str]) -> tuple[list[str], dict[str, int]]:
    index: dict[str, int] = {}
    for text in texts:
        index.setdefault(text, len(index))
    return list(index), index


def prepare_triplets(
    frames: Sequence[FrameScenes],
    semantic_map: SemanticMap,
    config: Config,
    encoder: TextEncoder,
    domain: str,
    rng: np.random.Generator,
) -> TripletData:
    """Split ``frames`` by position blocks, build and cap the pairs, and mine one negative per pair.

    ``encoder`` is the frozen encoder: it ranks hard negatives (the map's own embeddings are used
    for map strings, so the map must come from the same encoder).
    """
    from vlmgloc.perception.classes import class_vocabulary

    ft = config.finetune
    if not frames:
        raise ConfigError("no mapping frame with a gt pose and an annotation to fine-tune on")
    style = render_style(config)
    xy = np.array([f.pose[:2] for f in frames], dtype=np.float64)
    split = split_blocks(xy, ft.heldout_block_m, ft.heldout_fraction, rng)
    held = split.is_heldout(xy)
    train = [f for f, h in zip(frames, held.tolist()) if not h]
    heldout = [f for f, h in zip(frames, held.tolist()) if h]
    plan = AugmentPlan(tuple(ft.augmentations), ft.qs_variant_cap, (ft.drop_min, ft.drop_max))
    pairs, table = build_pairs(train, style, plan, rng, kinds=tuple(ft.pair_kinds))
    n_pairs = len(pairs)
    weights = {"query_map": ft.query_map_weight, "vlm_pair": 1.0, "same_cell": 1.0}
    pairs = sample_pairs(pairs, ft.max_triplets, rng, weights)
    vocabulary = class_vocabulary(domain)
    class_of = _class_function(domain)
    # frozen embeddings of the anchors actually used, and of every VLM string (the VLM negative pool)
    vlm_texts, vlm_id = _distinct([style.text(items) for f in train for items in f.passes])
    used = sorted({p.base for p in pairs})
    anchor_texts = [table.texts[b] for b in used]
    vlm_embeddings = encoder.encode(vlm_texts) if vlm_texts else np.zeros((0, encoder.dim), np.float32)
    anchor_embeddings = np.zeros((len(table.texts), encoder.dim), dtype=np.float32)
    anchor_embeddings[used] = vlm_embeddings[[vlm_id[t] for t in anchor_texts]] if used else 0.0
    anchor_classes = class_matrix(table.classes, vocabulary)
    # map pool: each distinct string at each lattice point where some heading sees it
    grid_xy = semantic_map.poses[:, :2]
    keys = np.unique(
        np.column_stack([np.arange(semantic_map.n_cells) // semantic_map.grid.heading_bins, semantic_map.string_index]),
        axis=0,
    )
    map_pool = scene_pool(
        semantic_map.strings,
        semantic_map.string_embeddings,
        grid_xy[keys[:, 0] * semantic_map.grid.heading_bins],
        keys[:, 1],
        split,
        class_of,
        vocabulary,
    )
    locations = [(vlm_id[style.text(items)], f.pose[:2]) for f in train for items in f.passes if style.text(items)]
    vlm_pool = scene_pool(
        vlm_texts,
        vlm_embeddings,
        np.array([xy for _, xy in locations]).reshape(-1, 2),
        np.array([t for t, _ in locations], dtype=np.int64),
        split,
        class_of,
        vocabulary,
    )
    triplets: list[Triplet] = []
    for pool, chosen in (
        (map_pool, [p for p in pairs if p.kind == "query_map"]),
        (vlm_pool, [p for p in pairs if p.kind != "query_map"]),
    ):
        triplets += mine_negatives(
            chosen,
            anchor_embeddings,
            pool,
            anchor_classes,
            ft.negative_distance_m,
            rng,
            ft.hard_negative_top,
            ft.random_negative_fraction,
        )
    order = rng.permutation(len(triplets))
    triplets = [triplets[i] for i in order.tolist()]
    stats = {
        "pairs_total": n_pairs,
        "pairs_sampled": len(pairs),
        "triplets": len(triplets),
        "by_kind": dict(Counter(t.kind for t in triplets)),
        "by_augmentation": dict(Counter(t.augmentation or "none" for t in triplets)),
        "hard_fraction": float(np.mean([t.hard for t in triplets])) if triplets else 0.0,
        "train_frames": len(train),
        "heldout_frames": len(heldout),
        "heldout_blocks": sorted([list(b) for b in split.heldout]),
        "block_m": split.block_m,
    }
    return TripletData(triplets, split, train, heldout, n_pairs, stats)
