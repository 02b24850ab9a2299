"""Triplet mining for encoder fine-tuning (Section 4.2): pure logic over texts, positions and embeddings.

Positive pairs are two descriptions of one place; negatives are descriptions of places more than
``T`` metres away, preferring *hard* ones (most similar under the frozen encoder, sharing a fixed
class with the anchor), which is what confuses retrieval in a lab of repeated desks and chairs.

Pair kinds (all from the mapping run):

- ``query_map``: a VLM description of a frame (query style) and the semantic map's scene string of
  that frame's pose cell. Test queries are matched against map strings, so this pair is the one
  that matters most; its negatives are map strings, and the *anchor* (the query side) is the one
  perturbed, as a month-later query differs from the map.
- ``vlm_pair``: the frame's two VLM passes (``annotation`` and ``extra_annotations``); the positive
  is perturbed (the paper's augmentation of positives); negatives are VLM strings.
- ``same_cell``: VLM descriptions of two frames in the same pose cell; negatives are VLM strings.

Held-out evaluation splits the mapping run into square position blocks (:func:`split_blocks`) so
that no held-out cell is seen in training.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import ConfigError
from vlmgloc.semantic.augment import augment_positive, render_items

if TYPE_CHECKING:
    from vlmgloc.perception.scene import SceneItem

__all__ = [
    "PAIR_KINDS",
    "FrameScenes",
    "PositivePair",
    "AnchorTable",
    "RenderStyle",
    "AugmentPlan",
    "build_pairs",
    "Triplet",
    "ScenePool",
    "BlockSplit",
    "split_blocks",
    "class_matrix",
    "sample_pairs",
    "mine_negatives",
]

PAIR_KINDS = ("query_map", "vlm_pair", "same_cell")


@dataclass(frozen=True)
class PositivePair:
    """Two texts of one place: ``anchor`` and ``positive``.

    Attributes:
        anchor, positive: the texts the encoder sees.
        xy: where the place is (metres, map frame): negatives are farther than T from here.
        classes: fixed classes in the scene (hard negatives share one).
        kind: one of :data:`PAIR_KINDS`.
        base: index of the unperturbed anchor text in the anchor embedding table (for mining).
        augmentation: name of the perturbation that made this pair, "" for none.
    """

    anchor: str
    positive: str
    xy: tuple[float, float]
    classes: frozenset[str]
    kind: str
    base: int
    augmentation: str = ""


@dataclass(frozen=True)
class FrameScenes:
    """The descriptions of one mapping frame: each VLM pass as items, and its cell's map string.

    Attributes:
        index: frame number in the mapping run.
        pose: (x, y, theta) ground-truth pose.
        cell: pose cell of the semantic map (-1 off the grid).
        passes: items of the ``annotation`` pass first, then of each ``extra_annotations`` pass.
        map_text: the semantic map's scene string of ``cell`` ("" when the cell sees nothing).
    """

    index: int
    pose: tuple[float, float, float]
    cell: int
    passes: tuple[tuple[SceneItem, ...], ...]
    map_text: str = ""


@dataclass(frozen=True)
class RenderStyle:
    """How item lists become text (the perception config's scene-string settings)."""

    include_perm_tags: bool = True
    max_items: int | None = None

    def text(self, items: Sequence[SceneItem]) -> str:
        return render_items(items, self.include_perm_tags, self.max_items)


@dataclass(frozen=True)
class AugmentPlan:
    """Which perturbations make extra pairs (names of ``augment.AUGMENTATIONS``) and how many QS variants."""

    names: tuple[str, ...] = ()
    qs_variant_cap: int = 0
    drop_range: tuple[int, int] = (1, 2)


@dataclass
class AnchorTable:
    """The distinct unperturbed anchor texts (``PositivePair.base`` indexes them) and their classes."""

    texts: list[str] = field(default_factory=list)
    classes: list[frozenset[str]] = field(default_factory=list)
    _index: dict[str, int] = field(default_factory=dict)

    def add(self, text: str, classes: frozenset[str]) -> int:
        index = self._index.get(text)
        if index is None:
            index = self._index[text] = len(self.texts)
            self.texts.append(text)
            self.classes.append(classes)
        return index


def _classes(items: Sequence[SceneItem]) -> frozenset[str]:
    return frozenset(item.cls for item in items if item.cls)


def build_pairs(
    frames: Sequence[FrameScenes],
    style: RenderStyle,
    plan: AugmentPlan,
    rng: np.random.Generator,
    kinds: Sequence[str] = PAIR_KINDS,
    same_cell_partners: int = 2,
) -> tuple[list[PositivePair], AnchorTable]:
    """Positive pairs of every kind (module docstring), unperturbed and perturbed, plus their anchor table.

    ``query_map`` pairs perturb the anchor (the query side), ``vlm_pair`` pairs the positive (second
    pass); ``same_cell`` pairs join each frame's first pass to the first passes of up to
    ``same_cell_partners`` later frames of its cell. Pairs whose two texts are equal or empty are skipped.
    """
    unknown = [k for k in kinds if k not in PAIR_KINDS]
    if unknown:
        raise ConfigError(f"unknown pair kind(s) {', '.join(unknown)} (choose from {', '.join(PAIR_KINDS)})")
    table = AnchorTable()
    pairs: list[PositivePair] = []

    def perturbed(items: Sequence[SceneItem]) -> list[tuple[str, str]]:
        if not plan.names and plan.qs_variant_cap <= 0:
            return []
        return augment_positive(
            items, rng, plan.names, plan.qs_variant_cap, plan.drop_range, style.include_perm_tags, style.max_items
        )

    def add(
        anchor: str,
        positive: str,
        frame: FrameScenes,
        classes: frozenset[str],
        kind: str,
        base: int,
        augmentation: str = "",
    ) -> None:
        if anchor and positive and anchor != positive:
            pairs.append(
                PositivePair(anchor, positive, (frame.pose[0], frame.pose[1]), classes, kind, base, augmentation)
            )

    for frame in frames:
        texts = [style.text(items) for items in frame.passes]
        for p, items in enumerate(frame.passes):
            if not texts[p]:
                continue
            classes = _classes(items)
            base = table.add(texts[p], classes)
            if "query_map" in kinds and frame.map_text:
                add(texts[p], frame.map_text, frame, classes, "query_map", base)
                for name, text in perturbed(items):
                    add(text, frame.map_text, frame, classes, "query_map", base, name)
            if "vlm_pair" in kinds:
                for q in range(p + 1, len(frame.passes)):
                    if not texts[q]:
                        continue
                    add(texts[p], texts[q], frame, classes, "vlm_pair", base)
                    for name, text in perturbed(frame.passes[q]):
                        add(texts[p], text, frame, classes, "vlm_pair", base, name)
    if "same_cell" in kinds:
        by_cell: dict[int, list[FrameScenes]] = defaultdict(list)
        for frame in frames:
            if frame.cell >= 0 and frame.passes:
                by_cell[frame.cell].append(frame)
        for members in by_cell.values():
            for i, frame in enumerate(members):
                anchor = style.text(frame.passes[0])
                if not anchor:
                    continue
                classes = _classes(frame.passes[0])
                base = table.add(anchor, classes)
                for other in members[i + 1 : i + 1 + same_cell_partners]:
                    add(anchor, style.text(other.passes[0]), frame, classes, "same_cell", base)
    return pairs, table


@dataclass(frozen=True)
class Triplet:
    """One training example: (anchor, positive, negative) plus where it came from."""

    anchor: str
    positive: str
    negative: str
    kind: str
    augmentation: str = ""
    hard: bool = True


@dataclass
class ScenePool:
    """Candidate negatives: distinct texts, their frozen embeddings, classes and every place they occur.

    Attributes:
        texts: (U) distinct texts.
        embeddings: (U, D) unit rows (frozen encoder).
        classes: (U, C) bool, text u shows class c.
        location_xy: (E, 2) places where some text occurs.
        location_text: (E,) which text occurs there.
        trainable: (E,) bool, the place may be used in training (False: held-out block).
    """

    texts: list[str]
    embeddings: NDArray[np.float32]
    classes: NDArray[np.bool_]
    location_xy: NDArray[np.float64]
    location_text: NDArray[np.int64]
    trainable: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        n = len(self.texts)
        self.embeddings = np.asarray(self.embeddings, dtype=np.float32).reshape(n, -1)
        self.classes = np.asarray(self.classes, dtype=bool).reshape(n, -1)
        self.location_xy = np.asarray(self.location_xy, dtype=np.float64).reshape(-1, 2)
        self.location_text = np.asarray(self.location_text, dtype=np.int64).reshape(-1)
        if self.location_text.shape[0] != self.location_xy.shape[0]:
            raise ConfigError("pool location_xy and location_text differ in length")
        if self.location_text.size and (self.location_text.min() < 0 or self.location_text.max() >= n):
            raise ConfigError("pool location_text points outside the text table")
        if self.trainable.size == 0:
            self.trainable = np.ones(self.location_text.shape[0], dtype=bool)
        self.trainable = np.asarray(self.trainable, dtype=bool).reshape(-1)

    @property
    def usable(self) -> NDArray[np.bool_]:
        """(U,) texts occurring at some trainable place (held-out-only texts never become negatives)."""
        out = np.zeros(len(self.texts), dtype=bool)
        out[self.location_text[self.trainable]] = True
        return out


@dataclass(frozen=True)
class BlockSplit:
    """Square position blocks of side ``block_m``; the listed ones are held out from training."""

    block_m: float
    heldout: frozenset[tuple[int, int]]

    def block_of(self, xy: ArrayLike) -> NDArray[np.int64]:
        """(N, 2) integer block of each position."""
        return np.floor(np.asarray(xy, dtype=np.float64).reshape(-1, 2) / self.block_m).astype(np.int64)

    def is_heldout(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """(N,) position lies in a held-out block."""
        blocks = self.block_of(xy)
        if not self.heldout:
            return np.zeros(blocks.shape[0], dtype=bool)
        held = np.array(sorted(self.heldout), dtype=np.int64)
        return (blocks[:, None, :] == held[None, :, :]).all(axis=2).any(axis=1)


def split_blocks(xy: ArrayLike, block_m: float, heldout_fraction: float, rng: np.random.Generator) -> BlockSplit:
    """Hold out whole blocks, in random order, until they hold ``heldout_fraction`` of the positions.

    Blocks are drawn until the held-out share reaches the fraction (so it may overshoot by one
    block); at least one block stays in training, and a positive fraction holds out at least one.
    """
    if block_m <= 0:
        raise ConfigError(f"block size must be positive, got {block_m}")
    if not 0.0 <= heldout_fraction < 1.0:
        raise ConfigError(f"held-out fraction must be in [0, 1), got {heldout_fraction}")
    split = BlockSplit(float(block_m), frozenset())
    blocks = split.block_of(xy)
    if heldout_fraction == 0.0 or blocks.shape[0] == 0:
        return split
    unique, counts = np.unique(blocks, axis=0, return_counts=True)
    if unique.shape[0] < 2:
        return split
    order = rng.permutation(unique.shape[0])
    target = heldout_fraction * blocks.shape[0]
    chosen: list[tuple[int, int]] = []
    total = 0
    for index in order[:-1].tolist():
        chosen.append((int(unique[index, 0]), int(unique[index, 1])))
        total += int(counts[index])
        if total >= target:
            break
    return BlockSplit(float(block_m), frozenset(chosen))


def class_matrix(class_sets: Sequence[frozenset[str] | set[str]], vocabulary: Sequence[str]) -> NDArray[np.bool_]:
    """(N, C) bool rows: which vocabulary classes each set holds (names outside it are ignored)."""
    code = {name: i for i, name in enumerate(vocabulary)}
    out = np.zeros((len(class_sets), len(vocabulary)), dtype=bool)
    for row, names in enumerate(class_sets):
        for name in names:
            column = code.get(name)
            if column is not None:
                out[row, column] = True
    return out


def sample_pairs(
    pairs: Sequence[PositivePair],
    max_pairs: int,
    rng: np.random.Generator,
    kind_weights: dict[str, float] | None = None,
) -> list[PositivePair]:
    """At most ``max_pairs`` pairs drawn without replacement, each kind weighted by ``kind_weights``.

    With the default weights a ``query_map`` pair is twice as likely to be kept as another pair.
    The kept pairs stay in their input order.
    """
    if max_pairs < 0:
        raise ConfigError(f"max_pairs must be >= 0, got {max_pairs}")
    if len(pairs) <= max_pairs:
        return list(pairs)
    weights = kind_weights or {"query_map": 2.0, "vlm_pair": 1.0, "same_cell": 1.0}
    w = np.array([float(weights.get(p.kind, 1.0)) for p in pairs], dtype=np.float64)
    if np.any(w < 0) or not np.any(w > 0):
        raise ConfigError(f"pair kind weights must be >= 0 and not all zero, got {weights}")
    positive = np.flatnonzero(w > 0)
    take = min(max_pairs, positive.size)
    chosen = rng.choice(positive, size=take, replace=False, p=w[positive] / w[positive].sum())
    return [pairs[i] for i in np.sort(chosen).tolist()]


def mine_negatives(
    pairs: Sequence[PositivePair],
    anchor_embeddings: NDArray[np.floating],
    pool: ScenePool,
    anchor_classes: NDArray[np.bool_],
    min_distance_m: float,
    rng: np.random.Generator,
    hard_top: int = 8,
    random_fraction: float = 0.2,
) -> list[Triplet]:
    """One negative per pair from ``pool``: a text occurring nowhere within ``min_distance_m`` of the pair.

    Hard choice (probability ``1 - random_fraction``): uniformly among the ``hard_top`` candidates most
    cosine-similar to the pair's unperturbed anchor that share a class with it (any far candidate
    when none shares one). Otherwise a uniformly random far candidate. Texts equal to the anchor or
    positive and texts occurring only in held-out blocks are never chosen; a pair with no candidate
    is dropped.

    Args:
        pairs: the positive pairs; ``pair.base`` indexes ``anchor_embeddings`` / ``anchor_classes``.
        anchor_embeddings: (A, D) frozen embeddings of the unperturbed anchors.
        pool: candidate negatives.
        anchor_classes: (A, C) bool classes of the unperturbed anchors (same vocabulary as the pool).
        min_distance_m: T, the minimum distance between a pair's place and any occurrence of its negative.
    """
    if min_distance_m <= 0:
        raise ConfigError(f"negative distance must be positive, got {min_distance_m}")
    if hard_top < 1 or not 0.0 <= random_fraction <= 1.0:
        raise ConfigError(f"need hard_top >= 1 and random_fraction in [0, 1], got {hard_top}, {random_fraction}")
    if not pairs or not pool.texts:
        return []
    from scipy.spatial import cKDTree

    xy = np.array([p.xy for p in pairs], dtype=np.float64)
    # texts with an occurrence near the pair are not negatives: mark them per pair through a KD-tree
    near = np.zeros((len(pairs), len(pool.texts)), dtype=bool)
    tree = cKDTree(pool.location_xy)
    for row, hits in enumerate(tree.query_ball_point(xy, r=min_distance_m)):
        if hits:
            near[row, pool.location_text[np.asarray(hits, dtype=np.int64)]] = True
    text_id = {text: i for i, text in enumerate(pool.texts)}
    for row, pair in enumerate(pairs):
        for text in (pair.anchor, pair.positive):
            index = text_id.get(text)
            if index is not None:
                near[row, index] = True
    candidate = ~near & pool.usable[None, :] & np.array([bool(t) for t in pool.texts])[None, :]
    anchors = np.asarray(anchor_embeddings, dtype=np.float32)
    pool_classes = pool.classes.astype(np.float32)
    use_random = rng.random(len(pairs)) < random_fraction
    picks = rng.random(len(pairs))
    out: list[Triplet] = []
    for row, pair in enumerate(pairs):
        options = np.flatnonzero(candidate[row])
        hard = not use_random[row]
        if hard and options.size:
            sharing = options[(pool_classes[options] @ anchor_classes[pair.base].astype(np.float32)) > 0]
            if sharing.size:
                options = sharing
            if options.size > hard_top:
                scores = pool.embeddings[options] @ anchors[pair.base]
                top = np.argpartition(-scores, hard_top - 1)[:hard_top]
                options = options[top[np.lexsort((options[top], -scores[top]))]]
        if options.size == 0:
            continue
        negative = int(options[min(int(picks[row] * options.size), options.size - 1)])
        out.append(Triplet(pair.anchor, pair.positive, pool.texts[negative], pair.kind, pair.augmentation, hard))
    return out
