"""SemanticMap container: similarity, top-K, class vectors, the constructor's consistency checks."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.semantic_maps import small_grid, small_map
from vlmgloc.errors import SemanticMapError
from vlmgloc.semantic.encoder import HashingEncoder
from vlmgloc.semantic.semantic_map import SemanticMap


def test_similarity_and_scores_gather_per_string():
    sm = small_map()
    enc = HashingEncoder()
    query = enc.encode(["red chair"])[0]
    expected_per_string = sm.string_embeddings @ query
    assert expected_per_string[0] == 0.0 and expected_per_string[1] == pytest.approx(1.0)
    np.testing.assert_allclose(sm.scores(query), expected_per_string[sm.string_index], atol=1e-6)
    poses = sm.poses[[1, 5, 2]]
    np.testing.assert_allclose(sm.similarity(query, poses), expected_per_string[sm.string_index[[1, 5, 2]]], atol=1e-6)
    outside = np.array([[100.0, 0.0, 0.0], [2.0, 2.5, 0.0]])
    assert np.all(sm.similarity(query, outside) == 0.0)
    assert np.all(sm.similarity(np.zeros(384), poses) == 0.0)
    emb = sm.embedding_at(np.vstack([poses, outside]))
    assert np.allclose(np.linalg.norm(emb[:3], axis=1), [1, 1, 1], atol=1e-6) or np.any(sm.string_index[[1, 5, 2]] == 0)
    assert np.all(emb[3:] == 0.0)


def test_top_k_order_and_ties():
    sm = small_map()
    query = HashingEncoder().encode(["red chair"])[0]
    idx, scores = sm.top_k(query, 3)
    # cells with string 1 ("red chair") are 1, 5, 9, ... -> the first three by index
    assert idx.tolist() == [1, 5, 9]
    assert np.allclose(scores, 1.0)
    assert np.all(np.diff(sm.top_k(query, sm.n_cells)[1]) <= 0)


def test_class_vectors_at():
    sm = small_map()
    poses = np.vstack([sm.poses[[3, 10]], [[50.0, 50.0, 0.0]]])
    out = sm.class_vectors_at(poses)
    assert out.shape == (3, 2, 3)
    assert np.array_equal(out[0], sm.class_vectors[3]) and np.array_equal(out[1], sm.class_vectors[10])
    assert np.all(out[2] == 0)


def test_constructor_rejects_inconsistent_arrays():
    grid = small_grid()
    emb = HashingEncoder().encode(["", "a"])
    with pytest.raises(SemanticMapError, match="string_index"):
        SemanticMap(grid, np.zeros(3), ["", "a"], emb)
    with pytest.raises(SemanticMapError, match="empty scene string"):
        SemanticMap(grid, np.zeros(grid.n_cells), ["", "a"], np.ones((2, 384)))
    with pytest.raises(SemanticMapError, match="outside"):
        SemanticMap(grid, np.full(grid.n_cells, 2), ["", "a"], emb)
