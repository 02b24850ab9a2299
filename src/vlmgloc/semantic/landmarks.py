"""Landmarks: the detections of one object (:mod:`vlmgloc.semantic.detections`) fused into one record.

Detections are fused by spatial proximity plus label similarity (token Dice, with a class gate: no
encoder needed), and objects seen in fewer than ``min_observations`` frames are dropped. Every label
variant is kept (the fine-tuning positives); the representative label is the medoid variant.

Clusters of one label group are then merged by extent: each detection's box width at its range gives the
object's width, and a minor cluster (few sightings) within a larger cluster's half width plus
``fusion_radius_m`` is the same object seen clipped by the image edge, from the side, or placed behind it
by a background depth reading. Without this step a 1.4 m window or a partition seen from all around
split into two to five landmarks (see ``docs/semantic-map.md`` for the measured effect).
"""

from __future__ import annotations

import functools
import logging
import re
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vlmgloc.categories import Domain
from vlmgloc.config import PerceptionConfig, SemanticMapConfig
from vlmgloc.errors import SemanticMapError
from vlmgloc.semantic.detections import Detections, detections_from_dataset

if TYPE_CHECKING:
    from vlmgloc.data import Dataset

__all__ = [
    "Landmark",
    "label_tokens",
    "label_similarity",
    "pairwise_label_similarity",
    "fuse_detections",
    "fuse_detections_with_members",
    "same_object_pairs",
    "ItemLabels",
    "run_indices",
    "build_landmarks",
    "mapping_detections",
]

log = logging.getLogger(__name__)

_WORD = re.compile(r"[a-z0-9]+")
_TAG = re.compile(r"^\s*\[[^\]]*\]\s*")
"""A leading permanence tag (``[Quasi-Static]``)."""
_STOPWORDS = frozenset(
    "a an the and or of with on in at to for from by near beside behind under over above below next its "
    "is are has have that this some two three one".split()
)
_MAX_LINKAGE_POINTS = 2500
"""Larger connected groups are pre-aggregated on a fine grid before hierarchical clustering."""
_MICRO_CELL_M = 0.05
_LINK_TILE_RADII = 8.0
"""Detections are linked one square tile of this many fusion radii at a time (bounded memory)."""
_PAIR_BUDGET = 1_000_000
"""At most this many candidate pairs in one block of :func:`_tile_pairs` (thousands of detections of one
frame stacked on one spot would otherwise make a block of tens of millions: memory grows with the square)."""
_MEDOID_CANDIDATES = 256
"""The representative label is chosen among this many most frequent variants (scored against all of them)."""
_DENSE_MEDOID_CELLS = 1 << 16
"""Up to this many (variant, word) cells a medoid counts shared words on a dense matrix."""
_EXTENT_QUANTILE = 75.0
"""A cluster's width is this percentile of its detections' widths (clipped views are narrower)."""
_MINOR_RATIO = 0.2
"""A cluster with at most this share of a neighbour's sightings is a satellite of it within
``half width + fusion_radius_m`` (outlier depths, clipped boxes); neighbours of similar counts stay apart."""


@dataclass
class Landmark:
    """One fused object of the mapping run.

    Attributes:
        id: index in the landmark table.
        x, y: fused map-frame position (metres).
        label: representative description (the medoid of the label variants).
        perm: permanence "S" or "QS" (majority of the sightings); None for grocery products.
        cls: fixed class (lab class or grocery category) by majority, or None.
        n_observations: sightings fused into this object.
        variants: every distinct label seen for it, most frequent first (for fine-tuning).
        variant_counts: how often each variant was seen.
    """

    id: int
    x: float
    y: float
    label: str
    perm: str | None = None
    cls: str | None = None
    n_observations: int = 1
    variants: list[str] = field(default_factory=list)
    variant_counts: list[int] = field(default_factory=list)

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "x": self.x,
            "y": self.y,
            "label": self.label,
            "perm": self.perm,
            "cls": self.cls,
            "n_observations": self.n_observations,
            "variants": list(self.variants),
            "variant_counts": list(self.variant_counts),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Landmark:
        try:
            return cls(
                id=int(data["id"]),
                x=float(data["x"]),
                y=float(data["y"]),
                label=str(data["label"]),
                perm=None if data.get("perm") is None else str(data["perm"]),
                cls=data.get("cls"),
                n_observations=int(data.get("n_observations", 1)),
                variants=[str(v) for v in data.get("variants", [])],
                variant_counts=[int(c) for c in data.get("variant_counts", [])],
            )
        except (KeyError, TypeError, ValueError) as error:
            raise SemanticMapError(f"bad landmark record {data!r}: {error}") from None


# --------------------------------------------------------------------------- label similarity
def _singular(word: str) -> str:
    if len(word) > 4 and word.endswith("ies"):
        return word[:-3] + "y"
    if len(word) > 3 and word.endswith("s") and not word.endswith("ss"):
        return word[:-1]
    return word


@functools.lru_cache(maxsize=1 << 16)
def _content_word(word: str) -> str | None:
    """A lower-case word's singular, None for a stop word (labels repeat their words: judged once)."""
    return None if word in _STOPWORDS else _singular(word)


def run_indices(starts: NDArray[np.int64], lengths: NDArray[np.int64]) -> NDArray[np.int64]:
    """The indices of consecutive runs, concatenated: ``starts[k], ..., starts[k] + lengths[k] - 1`` for each
    ``k`` in order (the entries of several rows of a CSR matrix, of several cells of a sorted table)."""
    return np.repeat(starts - np.cumsum(lengths) + lengths, lengths) + np.arange(int(lengths.sum()))


def label_tokens(label: str) -> frozenset[str]:
    """Content words of a label: lower case, singular, stop words and permanence tags removed."""
    text = str(label)
    text = (_TAG.sub("", text, count=1) if "[" in text else text).lower()
    return frozenset(c for c in map(_content_word, _WORD.findall(text)) if c is not None)


def label_similarity(a: str, b: str) -> float:
    """Token Dice coefficient 2|A & B| / (|A| + |B|) of two labels' content words (0 if either is empty)."""
    ta, tb = label_tokens(a), label_tokens(b)
    if not ta or not tb:
        return 0.0
    return 2.0 * len(ta & tb) / (len(ta) + len(tb))


def _token_matrix(texts: list[str]) -> sparse.csr_matrix:
    vocabulary: dict[str, int] = {}
    rows, cols = [], []
    for row, text in enumerate(texts):
        for token in label_tokens(text):
            rows.append(row)
            cols.append(vocabulary.setdefault(token, len(vocabulary)))
    data = np.ones(len(rows), dtype=np.float32)
    return sparse.csr_matrix((data, (rows, cols)), shape=(len(texts), max(len(vocabulary), 1)))


def pairwise_label_similarity(
    tokens: sparse.csr_matrix, a: NDArray[np.int64], b: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Token Dice of label pairs ``(a[i], b[i])`` given a binary (labels x vocabulary) matrix, vectorized."""
    if a.size == 0:
        return np.zeros(0, dtype=np.float64)
    sizes = np.asarray(tokens.sum(axis=1)).ravel()
    inter = np.asarray(tokens[a].multiply(tokens[b]).sum(axis=1)).ravel()
    total = sizes[a] + sizes[b]
    return np.divide(2.0 * inter, total, out=np.zeros_like(inter, dtype=np.float64), where=total > 0)


# --------------------------------------------------------------------------- fusion
def _compared_text(text: str, domain: str) -> str:
    """The part of an item text that identifies the object: a grocery item's product name (before
    ", brand, category", which neighbours on a shelf share), a lab item's whole label."""
    return text.split(", ")[0] if domain == Domain.GROCERY else text


def _majority(values: list[str | None], preference: tuple[str, ...] = ()) -> str | None:
    """Most common non-None value; ties go to the earliest in ``preference``, then the smallest."""
    counts = Counter(v for v in values if v is not None)
    if not counts:
        return None
    best = max(counts.values())
    tied = [v for v, c in counts.items() if c == best]
    ranked = [v for v in preference if v in tied]
    return ranked[0] if ranked else sorted(tied, key=str)[0]


def _cell_groups(xy: NDArray[np.float64], size: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Group points by square cells of ``size``: (group of each point, (G, 2) group centroids)."""
    cells = np.floor((xy - xy.min(axis=0)) / size).astype(np.int64)
    _, inverse = np.unique(cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1], return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)
    centroids = np.column_stack([np.bincount(inverse, xy[:, 0]), np.bincount(inverse, xy[:, 1])]) / counts[:, None]
    return inverse, centroids


def _split_component(xy: NDArray[np.float64], radius: float) -> NDArray[np.int64]:
    """Cluster labels within one label-connected group: average linkage cut at ``radius``."""
    n = xy.shape[0]
    if n == 1:
        return np.zeros(1, dtype=np.int64)
    centre = np.median(xy, axis=0)
    if np.max(np.linalg.norm(xy - centre, axis=1)) <= 0.5 * radius:
        return np.zeros(n, dtype=np.int64)
    points, inverse = xy, np.arange(n)
    if n > _MAX_LINKAGE_POINTS:
        inverse, points = _cell_groups(xy, _MICRO_CELL_M)
        if points.shape[0] > _MAX_LINKAGE_POINTS:
            inverse, points = _cell_groups(xy, 0.25 * radius)
    if points.shape[0] == 1:
        return np.zeros(n, dtype=np.int64)
    tree = linkage(points, method="average")
    labels = fcluster(tree, t=radius, criterion="distance").astype(np.int64) - 1
    return labels[inverse]


def _merge_by_extent(
    xy: NDArray[np.float64],
    widths: NDArray[np.float64],
    frames: NDArray[np.int64],
    cluster: NDArray[np.int64],
    radius: float,
) -> NDArray[np.int64]:
    """Merge the clusters of one label group that are one object by extent (see the module docstring).

    Clusters are visited by sightings, most first; each later one joins the nearest earlier host of
    which it has at most ``_MINOR_RATIO`` of the sightings and whose centre is within its half width
    (``_EXTENT_QUANTILE`` of its detections' widths) + ``radius``. Returns new cluster labels
    ``0..K-1`` for the members (``cluster`` labels are ``0..k-1``).

    A rule merging any cluster whose centre lies inside a host's extent, whatever its sightings, was
    measured too: it merged neighbouring chairs and monitors (box widths overestimate objects seen
    with background depth), absorbing 21 more ground-truth objects for 2 fewer extra landmarks.
    """
    k = int(cluster.max()) + 1
    if k == 1:
        return cluster
    by_cluster = np.argsort(cluster, kind="stable")
    bounds = np.searchsorted(cluster[by_cluster], np.arange(k + 1))
    centres = np.empty((k, 2), dtype=np.float64)
    half = np.empty(k, dtype=np.float64)
    sightings = np.empty(k, dtype=np.int64)
    for c in range(k):
        members = by_cluster[bounds[c] : bounds[c + 1]]
        centres[c] = _robust_centre(xy[members], radius)
        half[c] = 0.5 * float(np.percentile(widths[members], _EXTENT_QUANTILE))
        sightings[c] = np.unique(frames[members]).size
    order = np.lexsort((np.arange(k), -sightings))
    owner = np.arange(k)
    hosts: list[int] = []
    for c in order.tolist():
        if hosts:
            candidates = np.asarray(hosts)
            distance = np.linalg.norm(centres[candidates] - centres[c], axis=1)
            joined = (sightings[c] <= _MINOR_RATIO * sightings[candidates]) & (distance <= half[candidates] + radius)
            if joined.any():
                owner[c] = int(candidates[joined][np.argmin(distance[joined])])
                continue
        hosts.append(c)
    _, relabel = np.unique(owner, return_inverse=True)
    return relabel.ravel().astype(np.int64)[cluster]


def _clusters_of_groups(
    detections: Detections,
    group: NDArray[np.int64],
    n_groups: int,
    radius: float,
    merge_by_extent: bool,
    split: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.int64], int]:
    """Cluster of each detection and the cluster count: each linked group split (and merged by extent).

    Clusters are numbered group by group (groups in id order, a group's own clusters from 0); a group
    of one detection is one cluster and needs no work, so only the larger groups are visited, and of
    them only those ``split`` marks (None: all); an unmarked group stays one cluster.
    """
    order = np.argsort(group, kind="stable")
    sizes = np.bincount(group, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    n_sub = np.ones(n_groups, dtype=np.int64)
    subs: dict[int, NDArray[np.int64]] = {}
    visited = sizes > 1 if split is None else (sizes > 1) & split
    for g in np.flatnonzero(visited).tolist():
        members = order[starts[g] : starts[g + 1]]
        sub = _split_component(detections.xy[members], radius)
        if merge_by_extent and sub.max() > 0:
            sub = _merge_by_extent(
                detections.xy[members], detections.widths[members], detections.frames[members], sub, radius
            )
        subs[g] = sub
        n_sub[g] = int(sub.max()) + 1
    first_cluster = np.cumsum(n_sub) - n_sub
    cluster = first_cluster[group].astype(np.int64)
    for g, sub in subs.items():
        cluster[order[starts[g] : starts[g + 1]]] += sub
    return cluster, int(n_sub.sum())


def _robust_centre(xy: NDArray[np.float64], radius: float) -> NDArray[np.float64]:
    """Mean of the points within ``radius`` of the coordinate-wise median (the median if none)."""
    centre = np.median(xy, axis=0)
    near = np.linalg.norm(xy - centre, axis=1) <= radius
    return xy[near].mean(axis=0) if near.any() else centre


def _medoid(text_ids: NDArray[np.int64], counts: NDArray[np.int64], tokens: sparse.csr_matrix) -> int:
    """Index (into ``text_ids``) of the variant with the highest count-weighted token Dice to all sightings.

    Only the first :data:`_MEDOID_CANDIDATES` variants (callers pass them most frequent first) are candidates,
    so the work is (candidates x variants), not (variants x variants). The shared-word counts are exact
    integers whichever way they are counted: over a dense 0/1 matrix of the variants' own words where
    that is small (most landmarks: a few dozen variants and words, no sparse-matrix overhead), else
    sparse.
    """
    if text_ids.size == 1:
        return 0
    starts = tokens.indptr[text_ids].astype(np.int64)
    lengths = tokens.indptr[text_ids + 1].astype(np.int64) - starts
    entries = run_indices(starts, lengths)
    words, word = np.unique(tokens.indices[entries], return_inverse=True)
    n_candidates = min(text_ids.size, _MEDOID_CANDIDATES)
    if text_ids.size * words.size <= _DENSE_MEDOID_CELLS:
        rows = np.zeros((text_ids.size, words.size), dtype=tokens.dtype)
        rows[np.repeat(np.arange(text_ids.size), lengths), word.ravel()] = tokens.data[entries]
        inter = rows[:n_candidates] @ rows.T
        sizes = rows.sum(axis=1)
    else:
        sparse_rows = tokens[text_ids]
        inter = (sparse_rows[:n_candidates] @ sparse_rows.T).toarray()
        sizes = np.asarray(sparse_rows.sum(axis=1)).ravel()
    total = sizes[:n_candidates, None] + sizes[None, :]
    dice = np.divide(2.0 * inter, total, out=np.zeros_like(inter, dtype=np.float64), where=total > 0)
    return int(np.argmax(dice @ counts.astype(np.float64)))


def _linked_mask(
    pairs: NDArray[np.int64],
    text_id: NDArray[np.int64],
    tokens: sparse.csr_matrix,
    cls_id: NDArray[np.int64],
    domain: str,
    cfg: SemanticMapConfig,
) -> NDArray[np.bool_]:
    """(P,) whether the detections of each pair (row of ``pairs``) are one object's by label and class (see fusion)."""
    a, b = pairs[:, 0], pairs[:, 1]
    same_text = text_id[a] == text_id[b]
    similar = same_text.copy()
    if (~same_text).any():
        ta, tb = text_id[a[~same_text]], text_id[b[~same_text]]
        n_texts = tokens.shape[0]
        keys, inverse = np.unique(np.minimum(ta, tb) * n_texts + np.maximum(ta, tb), return_inverse=True)
        sims = pairwise_label_similarity(tokens, keys // n_texts, keys % n_texts)[inverse.ravel()]
        similar[~same_text] = sims >= cfg.label_similarity
    same_class = (cls_id[a] >= 0) & (cls_id[a] == cls_id[b])
    compatible = (cls_id[a] < 0) | (cls_id[b] < 0) | same_class
    keep = similar & compatible
    if domain == Domain.LAB and (same_class & ~similar).any():
        # VLM rewordings of one lab object can share few words; its class vouches for it
        relief = same_class & ~similar
        ta, tb = text_id[a[relief]], text_id[b[relief]]
        keep[relief] = pairwise_label_similarity(tokens, ta, tb) >= 0.5 * cfg.label_similarity
    return keep


@dataclass(frozen=True)
class ItemLabels:
    """Items' texts and classes tokenized once, for many same-object tests (:func:`same_object_pairs`).

    Attributes:
        texts: the distinct texts, in row order.
        text_id: (N,) each item's row of ``tokens`` (items of one text share it).
        tokens: (distinct texts x vocabulary) binary, the content words of each text's compared part.
        cls_id: (N,) each item's class code, -1 for none.
        domain: "lab" or "grocery" (which part of a text is compared).
    """

    texts: list[str]
    text_id: NDArray[np.int64]
    tokens: sparse.csr_matrix
    cls_id: NDArray[np.int64]
    domain: str

    @classmethod
    def of(cls, texts: list[str], classes: list[str | None], domain: str) -> ItemLabels:
        unique, text_id = np.unique(np.asarray(texts, dtype=object), return_inverse=True)
        distinct = [str(t) for t in unique]
        compared: dict[str, int] = {}  # texts of one compared part (a product's name) are tokenized once
        row = [compared.setdefault(_compared_text(t, domain), len(compared)) for t in distinct]
        tokens = _token_matrix(list(compared))[np.asarray(row, dtype=np.int64)]
        codes = {c: i for i, c in enumerate(sorted({c for c in classes if c is not None}))}
        cls_id = np.array([-1 if c is None else codes[c] for c in classes], dtype=np.int64)
        return cls(distinct, text_id.ravel().astype(np.int64), tokens, cls_id, domain)

    def item_tokens(self) -> sparse.csr_matrix:
        """(N x vocabulary) each item's row of ``tokens``."""
        return self.tokens[self.text_id]

    def same_object(self, pairs: NDArray[np.int64], cfg: SemanticMapConfig) -> NDArray[np.bool_]:
        """(P,) whether the items of each pair (row of ``pairs``) name one object (:func:`same_object_pairs`)."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if pairs.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        return _linked_mask(pairs, self.text_id, self.tokens, self.cls_id, self.domain, cfg)


def same_object_pairs(
    pairs: NDArray[np.int64], texts: list[str], classes: list[str | None], domain: str, cfg: SemanticMapConfig
) -> NDArray[np.bool_]:
    """(P,) whether each pair ``(i, j)`` of items (``texts[i]``, ``classes[i]``) names one object by the
    fusion's label and class rules (the test :func:`fuse_detections_with_members` links detections by)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    return ItemLabels.of(texts, classes, domain).same_object(pairs, cfg)


def _tile_pairs(xy: NDArray[np.float64], radius: float, tile: float, chunk: int = 1000) -> Iterable[NDArray[np.int64]]:
    """Every pair ``i < j`` of points within ``radius``, once, as (P, 2) blocks of at most ``chunk`` points' pairs.

    The points of one square tile are paired with the points of the tile grown by ``radius`` and a
    pair is kept from the side of its smaller index only, so the blocks together are ``query_pairs``
    in another order, while one block holds the pairs of ``chunk`` points, fewer where the tile's
    neighbourhood is so dense that a block could hold more than :data:`_PAIR_BUDGET` pairs (memory
    bounded by the budget, not by the map or the densest spot: dense shelves give 300 pairs per detection).
    """
    cells = np.floor((xy - xy.min(axis=0)) / tile).astype(np.int64)
    span = int(cells[:, 1].max()) + 1
    keys = cells[:, 0] * span + cells[:, 1]
    order = np.argsort(keys, kind="stable")
    tile_keys, starts = np.unique(keys[order], return_index=True)
    bounds = np.append(starts, len(order))
    tree = cKDTree(xy)
    for t in range(len(tile_keys)):
        members = order[bounds[t] : bounds[t + 1]]
        lo = xy[members].min(axis=0) - radius
        hi = xy[members].max(axis=0) + radius
        near = np.asarray(tree.query_ball_point((lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)), dtype=np.int64)
        near = near[np.all((xy[near] >= lo) & (xy[near] <= hi), axis=1)]
        near_tree = cKDTree(xy[near])
        step = max(1, min(chunk, _PAIR_BUDGET // max(len(near), 1)))
        for first in range(0, len(members), step):
            part = members[first : first + step]
            block = cKDTree(xy[part]).sparse_distance_matrix(near_tree, radius, output_type="ndarray")
            i, j = part[block["i"]], near[block["j"]]
            smaller = i < j
            yield np.column_stack([i[smaller], j[smaller]]).astype(np.int64)


def _linked_groups(
    detections: Detections,
    text_id: NDArray[np.int64],
    tokens: sparse.csr_matrix,
    cls_id: NDArray[np.int64],
    cfg: SemanticMapConfig,
) -> tuple[int, NDArray[np.int64]]:
    """Connected components of the linked-detection graph: (count, component of each detection).

    The links are found one tile at a time (:func:`_tile_pairs`) and each tile keeps only a spanning
    forest of its links (every node to the smallest node of its component), so memory grows with the
    detections, not with the pairs (5.3 million within 0.75 m among the 31 000 detections of the default
    store). The components, and scipy's numbering of them, are those of the whole graph.
    """
    n = len(detections)
    tails: list[NDArray[np.int64]] = []
    heads: list[NDArray[np.int64]] = []
    for pairs in _tile_pairs(detections.xy, cfg.fusion_radius_m, _LINK_TILE_RADII * cfg.fusion_radius_m):
        links = pairs[_linked_mask(pairs, text_id, tokens, cls_id, detections.domain, cfg)]
        if links.size == 0:
            continue
        nodes, local = np.unique(links, return_inverse=True)
        local = local.reshape(-1, 2)
        graph = sparse.coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(nodes),) * 2)
        _, component = connected_components(graph, directed=False)
        root = np.full(int(component.max()) + 1, len(nodes), dtype=np.int64)
        np.minimum.at(root, component, np.arange(len(nodes)))
        tails.append(nodes)
        heads.append(nodes[root[component]])
    tail = np.concatenate(tails) if tails else np.zeros(0, dtype=np.int64)
    head = np.concatenate(heads) if heads else np.zeros(0, dtype=np.int64)
    forest = sparse.coo_matrix((np.ones(len(tail)), (tail, head)), shape=(n, n))
    n_groups, group = connected_components(forest, directed=False)
    return int(n_groups), group.astype(np.int64)


def fuse_detections(detections: Detections, cfg: SemanticMapConfig) -> list[Landmark]:
    """The landmarks of :func:`fuse_detections_with_members`."""
    return fuse_detections_with_members(detections, cfg)[0]


Eligible = Callable[[NDArray[np.int64], int], NDArray[np.bool_]]
"""``eligible(label, n_labels)``: given a label per detection (``0..n_labels-1``), which labels' detections
may together become a landmark."""


def fuse_detections_with_members(
    detections: Detections,
    cfg: SemanticMapConfig,
    merge_by_extent: bool | None = None,
    eligible: Eligible | None = None,
) -> tuple[list[Landmark], NDArray[np.int64]]:
    """Fuse detections of the same object into landmarks seen in >= ``cfg.min_observations`` frames.

    Two detections are linked when they lie within ``cfg.fusion_radius_m`` of each other, their label
    similarity is >= ``cfg.label_similarity`` (half of it for two lab labels of the same fixed class)
    and their fixed classes do not disagree. Each linked group
    is split by average-linkage clustering at ``fusion_radius_m`` (so a row of similar chairs does
    not chain into one object), then clusters that are one object by extent are merged again
    (:func:`_merge_by_extent`). Landmarks are numbered in order of their first sighting.
    Also returns the landmark id of each detection (-1: its cluster had too few sightings).
    ``merge_by_extent`` (default: ``cfg.merge_by_extent``) switches the extent merge on or off.

    ``eligible`` (None: every cluster) adds a condition a cluster must meet to become a landmark; it is
    asked of the linked groups first, and a group it rejects is not split (its clusters are never made
    landmarks), so it must reject every part of a group it rejects (a count of sightings, of runs with
    enough sightings: anything that only grows with the members). The landmarks are the same as without
    the groups' early rejection, found with less work where most groups fail it (``update-map``'s
    candidates).
    """
    n = len(detections)
    if n == 0:
        return [], np.zeros(0, dtype=np.int64)
    radius = cfg.fusion_radius_m
    labels = ItemLabels.of(detections.texts, detections.classes, detections.domain)
    unique_texts, text_id = labels.texts, labels.text_id

    n_groups, group = _linked_groups(detections, text_id, labels.tokens, labels.cls_id, cfg)

    cluster, n_clusters = _clusters_of_groups(
        detections,
        group,
        n_groups,
        radius,
        cfg.merge_by_extent if merge_by_extent is None else merge_by_extent,
        None if eligible is None else eligible(group, n_groups),
    )
    keep = np.ones(n_clusters, dtype=bool) if eligible is None else eligible(cluster, n_clusters)
    # sightings = distinct frames per cluster; only clusters with enough of them become landmarks
    frame_pairs = np.unique(cluster * (int(detections.frames.max()) + 1) + detections.frames)
    n_frames_of = np.bincount(frame_pairs // (int(detections.frames.max()) + 1), minlength=n_clusters)
    by_cluster = np.argsort(cluster, kind="stable")
    starts = np.searchsorted(cluster[by_cluster], np.arange(n_clusters + 1))
    first_seen = np.full(n_clusters, n, dtype=np.int64)
    np.minimum.at(first_seen, cluster, np.arange(n))

    landmarks: list[Landmark] = []
    member_of = np.full(n, -1, dtype=np.int64)
    for c in np.argsort(first_seen, kind="stable"):
        n_frames = int(n_frames_of[c])
        if n_frames < cfg.min_observations or not keep[c]:
            continue
        members = by_cluster[starts[c] : starts[c + 1]]
        member_of[members] = len(landmarks)
        ids, counts = np.unique(text_id[members], return_counts=True)
        ranked = sorted(zip(ids.tolist(), counts.tolist()), key=lambda kv: (-kv[1], unique_texts[kv[0]]))
        ids = np.array([i for i, _ in ranked], dtype=np.int64)
        counts = np.array([c for _, c in ranked], dtype=np.int64)
        variants = [unique_texts[i] for i in ids]
        x, y = _robust_centre(detections.xy[members], radius)
        landmarks.append(
            Landmark(
                id=len(landmarks),
                x=float(x),
                y=float(y),
                label=variants[_medoid(ids, counts, labels.tokens)],
                perm=_majority([detections.perms[i] for i in members], preference=("QS", "S")),
                cls=_majority([detections.classes[i] for i in members]),
                n_observations=n_frames,
                variants=variants,
                variant_counts=counts.tolist(),
            )
        )
    log.info("fused %d detections into %d landmarks (>= %d sightings)", n, len(landmarks), cfg.min_observations)
    return landmarks, member_of


def mapping_detections(
    dataset: Dataset, perception: PerceptionConfig, cfg: SemanticMapConfig, progress: bool = False
) -> Detections:
    """Detections of a dataset's mapping sequences within the map's visibility range (the one
    ``resolve_camera_visibility`` gives the raycast)."""
    from vlmgloc.semantic.visibility import resolve_camera_visibility

    max_range_m = resolve_camera_visibility(cfg, dataset.camera).max_range_m
    return detections_from_dataset(dataset, perception, progress, max_range_m)


def build_landmarks(
    dataset: Dataset, perception: PerceptionConfig, cfg: SemanticMapConfig, progress: bool = False
) -> list[Landmark]:
    """:func:`mapping_detections` fused into landmarks."""
    return fuse_detections(mapping_detections(dataset, perception, cfg, progress), cfg)
