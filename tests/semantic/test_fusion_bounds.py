"""Fusion's memory grows with the detections, not with their square: thousands of detections stacked on one spot
(one runaway answer) are paired in blocks of at most _PAIR_BUDGET candidates, and a cluster of thousands of label
variants picks its medoid among the most frequent ones."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

import vlmgloc.semantic.landmarks as landmarks
from vlmgloc.semantic.landmarks import _medoid, _tile_pairs, _token_matrix


def test_stacked_detections_are_paired_within_the_budget_and_every_pair_once(monkeypatch):
    monkeypatch.setattr(landmarks, "_PAIR_BUDGET", 5_000)
    rng = np.random.default_rng(0)
    xy = np.vstack([rng.normal([2.0, 3.0], 0.01, (800, 2)), rng.uniform(0.0, 20.0, (300, 2))])
    blocks = list(_tile_pairs(xy, 0.5, 4.0))
    assert max(len(b) for b in blocks) <= 5_000  # 800 stacked points: 320,000 pairs, never in one block
    found = np.vstack(blocks)
    expected = cKDTree(xy).query_pairs(0.5, output_type="ndarray")
    assert len(found) == len(expected) > 300_000
    assert set(map(tuple, found.tolist())) == set(map(tuple, expected.tolist()))


def test_the_medoid_of_a_few_variants_is_unchanged_and_of_thousands_is_among_the_frequent(monkeypatch):
    texts = ["grey partition panel", "grey upholstered partition panel", "partition", "blue office chair"]
    tokens = _token_matrix(texts)
    ids, counts = np.arange(4), np.array([5, 3, 1, 1])
    best = _medoid(ids, counts, tokens)
    monkeypatch.setattr(landmarks, "_MEDOID_CANDIDATES", 2)
    assert _medoid(ids, counts, tokens) == best == 0  # the best is a frequent one: the same answer
    many = [f"grey partition panel {i}" for i in range(5000)]
    tokens = _token_matrix(many)
    monkeypatch.setattr(landmarks, "_MEDOID_CANDIDATES", 256)
    choice = _medoid(np.arange(5000), np.ones(5000, dtype=np.int64), tokens)
    assert 0 <= choice < 256


def test_the_medoid_counts_shared_words_alike_on_a_dense_and_a_sparse_matrix(monkeypatch):
    """A small landmark's medoid counts shared words on a dense matrix of its variants' words, a large
    one's on the sparse rows: both give the same choice for the same variants (ties included)."""
    rng = np.random.default_rng(2)
    vocabulary = [f"word{i}" for i in range(40)]
    texts = [" ".join(rng.choice(vocabulary, size=int(rng.integers(1, 6)))) for _ in range(300)] + ["", "the of"]
    tokens = _token_matrix(texts)
    for trial in range(60):
        ids = rng.choice(len(texts), size=int(rng.integers(2, 40)), replace=False)
        counts = rng.integers(1, 4, size=ids.size) if trial % 2 else np.ones(ids.size, dtype=np.int64)
        monkeypatch.setattr(landmarks, "_DENSE_MEDOID_CELLS", 1 << 30)
        dense = _medoid(ids, counts, tokens)
        monkeypatch.setattr(landmarks, "_DENSE_MEDOID_CELLS", 0)
        assert _medoid(ids, counts, tokens) == dense
