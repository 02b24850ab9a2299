"""SemanticMap container: cell lookup, similarity, class vectors, persistence, mismatch errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.fixtures.semantic_maps import small_grid, small_map
from vlmgloc.errors import SemanticMapError
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.encoder import HashingEncoder
from vlmgloc.semantic.semantic_map import PoseGrid, SemanticMap


def test_cell_of_known_answers():
    grid = small_grid()
    poses = np.array(
        [
            [1.0, 2.0, 0.0],  # lattice (0, 0), heading 0 -> cell 0
            [1.74, 2.26, np.pi / 2],  # nearest lattice (row 1, col 1) = xy 4, heading bin 1 -> 17
            [1.5, 2.0, -np.pi / 2],  # xy 1, bin 3 -> 7
            [1.5, 2.0, np.pi],  # xy 1, bin 2 -> 6
            [1.5, 2.0, -3.0],  # -3 rad is nearest to pi -> bin 2 -> 6
            [2.0, 2.5, 0.0],  # lattice (1, 2) has no cell
            [0.6, 2.0, 0.0],  # left of the lattice
            [np.nan, 2.0, 0.0],
        ]
    )
    assert grid.cell_of(poses).tolist() == [0, 17, 7, 6, 6, -1, -1, -1]
    # every cell's own pose maps back to it
    assert np.array_equal(grid.cell_of(grid.poses()), np.arange(grid.n_cells))


def test_over_free_space_keeps_free_lattice_points():
    grid_values = np.zeros((20, 40), dtype=np.int8)  # 2 m x 4 m at 0.1 m
    grid_values[:, 22:24] = 100  # a wall at x in [2.2, 2.4)
    occ = OccupancyMap.from_array(grid_values, 0.1, (0.0, 0.0, 0.0))
    grid = PoseGrid.over_free_space(occ, 0.5, 8)
    assert grid.origin == pytest.approx((0.25, 0.25))  # 0.1 m cells: the centre of cell (2, 2)
    assert grid.shape == (4, 8)
    xy = grid.xy
    assert np.all(occ.is_free(xy))
    assert grid.n_xy == 4 * 8 - 4  # the lattice column x = 2.25 lies in the wall
    assert not np.any(np.isclose(xy[:, 0], 2.25))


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


def test_save_load_round_trip(tmp_path):
    sm = small_map()
    sm.save(tmp_path / "m")
    back = SemanticMap.load(tmp_path / "m", encoder_fingerprint="hashing-384:v1")
    assert back.strings == sm.strings
    assert np.array_equal(back.string_index, sm.string_index)
    assert np.array_equal(back.string_embeddings, sm.string_embeddings)
    assert np.array_equal(back.class_vectors, sm.class_vectors)
    assert np.array_equal(back.grid.xy_index, sm.grid.xy_index)
    assert back.grid.origin == sm.grid.origin and back.grid.heading_bins == 4
    assert back.landmarks == sm.landmarks
    assert back.class_names == ["chair", "door"] and back.config == sm.config
    assert back.encoder_precision == "fp32"
    assert np.array_equal(back.poses, sm.poses)


def test_load_mismatch_errors(tmp_path):
    occ = OccupancyMap.from_array(np.zeros((10, 10), dtype=np.int8), 0.1)
    sm = small_map()
    sm.map_hash = occ.content_hash
    folder = sm.save(tmp_path / "m")
    SemanticMap.load(folder, occupancy_map=occ)
    with pytest.raises(SemanticMapError, match="encoder"):
        SemanticMap.load(folder, encoder_fingerprint="all-MiniLM-L6-v2")
    other = OccupancyMap.from_array(np.full((10, 10), 100, dtype=np.int8), 0.1)
    with pytest.raises(SemanticMapError, match="occupancy map"):
        SemanticMap.load(folder, occupancy_map=other)
    with pytest.raises(SemanticMapError, match="missing"):
        SemanticMap.load(tmp_path / "nothing")
    meta = json.loads((folder / "meta.json").read_text())
    meta["format_version"] = 99
    (folder / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SemanticMapError, match="format_version"):
        SemanticMap.load(folder)


def test_constructor_rejects_inconsistent_arrays():
    grid = small_grid()
    emb = HashingEncoder().encode(["", "a"])
    with pytest.raises(SemanticMapError, match="string_index"):
        SemanticMap(grid, np.zeros(3), ["", "a"], emb)
    with pytest.raises(SemanticMapError, match="empty scene string"):
        SemanticMap(grid, np.zeros(grid.n_cells), ["", "a"], np.ones((2, 384)))
    with pytest.raises(SemanticMapError, match="outside"):
        SemanticMap(grid, np.full(grid.n_cells, 2), ["", "a"], emb)


def _other_map() -> SemanticMap:
    """The small map with different strings per cell (a map of another building, say)."""
    sm = small_map()
    return SemanticMap(
        grid=sm.grid,
        string_index=sm.string_index[::-1].copy(),
        strings=sm.strings,
        string_embeddings=sm.string_embeddings,
        class_names=sm.class_names,
        class_vectors=sm.class_vectors[::-1].copy(),
        landmarks=sm.landmarks,
        encoder_name=sm.encoder_name,
        encoder_fingerprint=sm.encoder_fingerprint,
        map_hash=sm.map_hash,
        config=sm.config,
    )


@pytest.mark.parametrize("killed_at", [1, 2])
def test_a_save_killed_between_its_renames_never_loads_as_a_valid_map(tmp_path, monkeypatch, killed_at):
    """Fault injection: the process dies at the first or second rename of a save over an older map."""
    import os

    folder = small_map().save(tmp_path / "m")
    real_replace = os.replace
    calls = {"n": 0}

    def dying_replace(src, dst):
        calls["n"] += 1
        if calls["n"] == killed_at:
            raise KeyboardInterrupt("killed")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", dying_replace)
    with pytest.raises(KeyboardInterrupt):
        _other_map().save(folder)
    monkeypatch.setattr(os, "replace", real_replace)
    if killed_at == 1:  # nothing renamed yet: the old map is intact
        assert np.array_equal(SemanticMap.load(folder).string_index, small_map().string_index)
    else:  # new arrays beside the old meta: refused, never a silently wrong map
        with pytest.raises(SemanticMapError, match="does not belong"):
            SemanticMap.load(folder)
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    _other_map().save(folder)
    assert np.array_equal(SemanticMap.load(folder).string_index, _other_map().string_index)


def test_arrays_copied_from_another_map_are_refused(tmp_path):
    first, second = small_map().save(tmp_path / "a"), _other_map().save(tmp_path / "b")
    (first / "arrays.npz").write_bytes((second / "arrays.npz").read_bytes())
    with pytest.raises(SemanticMapError, match="content hash"):
        SemanticMap.load(first)
