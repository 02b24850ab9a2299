"""Top-K retrieval: numpy canonical order, faiss agreement on the same data."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.semantic_maps import random_map
from vlmgloc.errors import SemanticMapError
from vlmgloc.semantic.retrieval import canonical_top_k


def test_canonical_top_k_breaks_ties_by_index():
    scores = np.array([0.5, 0.9, 0.5, 0.9, 0.1, 0.5])
    idx, top = canonical_top_k(scores, 4)
    assert idx.tolist() == [1, 3, 0, 2] and top.tolist() == pytest.approx([0.9, 0.9, 0.5, 0.5])
    assert canonical_top_k(scores, 100)[0].tolist() == [1, 3, 0, 2, 5, 4]
    assert canonical_top_k(scores, 0)[0].size == 0


@pytest.mark.parametrize("k", [1, 7, 400, 5000])
def test_faiss_matches_numpy(k):
    rng = np.random.default_rng(k)
    sm = random_map(rng)
    for _ in range(3):
        query = rng.normal(size=384)
        idx_np, s_np = sm.top_k(query, k)
        idx_fa, s_fa = sm.top_k(query, k, backend="faiss")
        assert np.array_equal(idx_np, idx_fa)
        np.testing.assert_allclose(s_np, s_fa, atol=1e-5)
        full = sm.scores(query)
        assert np.all(full[idx_np] == s_np)
        assert s_np[-1] >= np.sort(full)[-min(k, full.size)] - 1e-7


def test_zero_query_returns_first_cells():
    sm = random_map(np.random.default_rng(0))
    for backend in ("numpy", "faiss"):
        idx, scores = sm.top_k(np.zeros(384), 5, backend=backend)
        assert idx.tolist() == [0, 1, 2, 3, 4] and np.all(scores == 0)


def test_hnsw_view_weights_are_the_exact_cosines_and_its_top_k_is_near_exact():
    """An ``hnsw`` view scores particles from their own strings (the same cosines as the full scan, 0 off
    the grid) and answers top-K from the graph: canonical order, true cosines, nearly the exact cells."""
    rng = np.random.default_rng(4)
    sm = random_map(rng, n_xy=2000, n_strings=3000)
    view = sm.with_retrieval("hnsw")
    assert ("hnsw", 128) in sm._indexes  # built with the view, so no filter step pays for it
    assert view.retrieval == "hnsw" and sm.retrieval == "exact"
    assert view.string_embeddings is sm.string_embeddings  # a view: nothing copied
    poses = np.column_stack([rng.uniform(-2, 60, 500), rng.uniform(-2, 12, 500), rng.uniform(-np.pi, np.pi, 500)])
    recall = []
    for _ in range(5):
        query = rng.normal(size=384)
        exact = sm.similarity(query, poses)
        assert (exact == 0).any() and (exact != 0).any()  # some poses are off the grid
        np.testing.assert_allclose(view.similarity(query, poses), exact, atol=1e-6)
        idx, scores = view.top_k(query, 50)
        np.testing.assert_allclose(scores, sm.scores(query)[idx], atol=1e-5)
        assert np.array_equal(idx, canonical_top_k(scores, 50, candidates=idx)[0])
        recall.append(len(set(idx.tolist()) & set(sm.top_k(query, 50)[0].tolist())) / 50)
    assert np.mean(recall) >= 0.9
    assert view.string_index_of("hnsw") is sm.string_index_of("hnsw")  # one index, built once


def test_auto_retrieval_picks_hnsw_only_for_large_maps():
    sm = random_map(np.random.default_rng(1))
    assert sm.with_retrieval("auto", min_strings=301) is sm
    assert sm.with_retrieval("auto", min_strings=300).retrieval == "hnsw"
    assert sm.with_retrieval("exact") is sm
    with pytest.raises(SemanticMapError, match="unknown retrieval"):
        sm.with_retrieval("ivf")


@pytest.mark.parametrize("kind", ["exact", "hnsw"])
def test_top_1_is_one_index_search(kind):
    """The recovery monitor's map-wide best cosine (top-1 at every semantic step) costs one search,
    not two: the first request holds one string more, so a lower last score settles the ties."""
    sm = random_map(np.random.default_rng(0), n_xy=2000, n_strings=3000)
    index = sm.string_index_of(kind)
    searches = []
    inner = index._index

    class Counting:
        def search(self, *args):
            searches.append(args)
            return inner.search(*args)

    index._index = Counting()
    for seed in range(10):
        query = np.random.default_rng(seed).normal(size=384)
        assert sm.top_k(query, 1, backend="faiss" if kind == "exact" else "hnsw")[1][0] <= sm.scores(query).max() + 1e-6
    assert len(searches) == 10


def test_best_score_is_the_score_of_the_top_cell_for_every_retrieval():
    sm = random_map(np.random.default_rng(4), n_xy=2000, n_strings=3000)
    # the best string of some queries has no cell: the answer must come from the strings in use
    unused = np.setdiff1d(np.arange(len(sm.strings)), sm.string_index)
    assert len(unused)
    hnsw = sm.with_retrieval("hnsw", 0, 128)
    rng = np.random.default_rng(5)
    queries = [rng.normal(size=384) for _ in range(30)] + [sm.string_embeddings[i] for i in unused[:10]]
    for query in queries:
        assert sm.best_score(query) == pytest.approx(float(sm.top_k(query, 1)[1][0]), abs=1e-6)
        assert sm.best_score(query) == pytest.approx(float(sm.scores(query).max()), abs=1e-6)
        assert hnsw.best_score(query) == pytest.approx(float(hnsw.top_k(query, 1)[1][0]), abs=1e-6)
    with pytest.raises(SemanticMapError, match="dimension"):
        hnsw.best_score(np.ones(5))
