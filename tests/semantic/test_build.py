"""Semantic map build end to end on a small hand-built dataset (hashing encoder)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.semantic.worlds import room_map, write_dataset
from vlmgloc.config import preset
from vlmgloc.data import CameraModel, Dataset
from vlmgloc.perception.classes import class_vocabulary
from vlmgloc.perception.scene import SceneItem, scene_string
from vlmgloc.semantic.build import build_semantic_map, semantic_map_from_landmarks
from vlmgloc.semantic.encoder import HashingEncoder
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.semantic.visibility import visible_landmarks


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = write_dataset(tmp_path_factory.mktemp("room"), np.random.default_rng(7))
    dataset = Dataset.open(root)
    config = preset("lab", semantic_map={"heading_bins": 8})
    return dataset, config, build_semantic_map(dataset, config, HashingEncoder(), progress=False)


def test_build_strings_match_the_shared_scene_string(built):
    dataset, config, sm = built
    assert len(sm.landmarks) == 5
    assert sm.grid.heading_bins == 8 and sm.n_cells == sm.grid.n_xy * 8
    assert sm.map_hash == dataset.map.content_hash and sm.encoder_fingerprint == "hashing-384:v1"
    assert sm.encoder_precision == "fp32"  # recorded in meta.json beside the fingerprint
    assert sm.strings[0] == "" and not np.any(sm.string_embeddings[0])
    assert len(set(sm.strings)) == len(sm.strings)
    table = visible_landmarks(
        sm.grid.xy,
        8,
        np.array([[lm.x, lm.y] for lm in sm.landmarks]),
        dataset.map,
        sm.visibility.fov_deg,
        sm.visibility.max_range_m,
    )
    rng = np.random.default_rng(0)
    for cell in rng.choice(sm.n_cells, 40, replace=False):
        visible = table.of_cell(int(cell))
        items = [SceneItem(sm.landmarks[j].label, sm.landmarks[j].perm) for j in visible]
        assert sm.strings[sm.string_index[cell]] == scene_string(items, True, 24)
    np.testing.assert_allclose(sm.string_embeddings, HashingEncoder().encode(sm.strings), atol=1e-6)


def test_class_vectors_count_visible_classes(built):
    dataset, config, sm = built
    assert sm.class_names == class_vocabulary("lab")
    chair = sm.class_names.index("chair")
    counts = sm.class_vectors[:, chair, 0]
    assert counts.max() == 2
    two = int(np.flatnonzero(counts == 2)[0])
    assert sm.strings[sm.string_index[two]].count("chair") >= 2
    zero = sm.class_vectors[:, :, 0] == 0
    assert np.all(sm.class_vectors[zero][:, 1:] == 0)
    present = ~zero
    assert np.all(sm.class_vectors[present][:, 1] > 0)
    assert np.all(np.abs(sm.class_vectors[present][:, 2]) <= np.radians(sm.visibility.fov_deg) / 2 + 1e-6)


def test_save_load_keeps_built_map(built, tmp_path):
    dataset, _, sm = built
    sm.save(tmp_path / "map")
    back = SemanticMap.load(tmp_path / "map", occupancy_map=dataset.map, encoder_fingerprint="hashing-384:v1")
    assert back.landmarks == sm.landmarks and back.strings == sm.strings
    query = HashingEncoder().encode(["black mesh office chair"])[0]
    np.testing.assert_array_equal(back.scores(query), sm.scores(query))
    assert back.config["semantic_map"]["heading_bins"] == 8


def test_similarity_peaks_where_the_query_objects_are_seen():
    occ = room_map()
    landmarks = [Landmark(0, 2.0, 0.2, "red fire extinguisher", "S"), Landmark(1, 8.0, 6.8, "blue recycling bin", "QS")]
    camera = CameraModel(hfov_deg=80.5, width=640, height=480, max_range_m=10.0)
    sm = semantic_map_from_landmarks(occ, landmarks, preset("lab"), HashingEncoder(), progress=False, camera=camera)
    query = HashingEncoder().encode(["[Static] red fire extinguisher"])[0]
    idx, scores = sm.top_k(query, 10)
    assert scores[0] == pytest.approx(1.0, abs=1e-6)
    best = sm.poses[idx]
    # the best cells look at the extinguisher (south wall, x = 2): heading points at it
    direction = np.arctan2(0.2 - best[:, 1], 2.0 - best[:, 0])
    assert np.all(np.abs((direction - best[:, 2] + np.pi) % (2 * np.pi) - np.pi) <= np.radians(40.25) + 1e-9)


def test_build_map_command(built, tmp_path):
    from vlmgloc.cli import main

    dataset, _, _ = built
    out = tmp_path / "cli_map"
    rc = main(
        [
            "build-map",
            str(dataset.root),
            "--encoder",
            "hashing",
            "--out",
            str(out),
            "--plot",
            "mapping:3",
            "--no-progress",
        ]
    )
    assert rc == 0
    assert {p.name for p in out.iterdir()} >= {"arrays.npz", "meta.json", "config.yaml", "similarity.png"}
    loaded = SemanticMap.load(out, occupancy_map=dataset.map, encoder_fingerprint="hashing-384:v1")
    assert loaded.grid.heading_bins == 24  # the dataset's domain preset (lab)
    assert main(["build-map", str(tmp_path / "missing"), "--encoder", "hashing"]) == 1


def test_cell_scenes_are_the_shared_scene_string_of_each_cells_kept_landmarks():
    """cell_scenes composes each string from per-landmark pieces; it must equal scene_string of the
    cell's ``max_items`` nearest landmarks (ties by label) for every cell: labels that differ only by
    case or spacing, labels that normalize to nothing, tagged and untagged permanence, one label twice."""
    from vlmgloc.semantic.build import cell_scenes
    from vlmgloc.semantic.visibility import VisibilityTable

    labels = ["Chair", "chair", "  red   chair ", "desk;lamp", "...", "Monitor", "monitor", "Door", "chair", "b"]
    perms = ["QS", "QS", None, "S", "D", "QS", "S", None, "QS", "D"]
    landmarks = [
        Landmark(id=i, x=float(i), y=0.0, label=label, perm=perm, cls=None, n_observations=3)
        for i, (label, perm) in enumerate(zip(labels, perms))
    ]
    rng = np.random.default_rng(4)
    n_cells = 60
    rows = [
        (cell, lm, float(rng.choice([1.0, 2.0, 3.0, rng.uniform(0.5, 6.0)])), float(rng.uniform(-0.5, 0.5)))
        for cell in range(n_cells)
        if cell % 7  # some cells see nothing
        for lm in rng.choice(len(landmarks), size=int(rng.integers(1, 9)), replace=False).tolist()
    ]
    rows.sort(key=lambda r: (r[0], r[2], r[1]))
    table = VisibilityTable(*(np.array(column) for column in zip(*rows)))
    for include_tags in (True, False):
        for max_items in (None, 3):
            scenes = cell_scenes(table, n_cells, landmarks, include_tags, max_items)
            assert scenes.strings[0] == "" and len(set(scenes.strings)) == len(scenes.strings)
            for cell in range(n_cells):
                seen = [r for r in rows if r[0] == cell]
                seen.sort(key=lambda r: (r[2], labels[r[1]].casefold(), labels[r[1]], perms[r[1]] or "", r[1]))
                kept = seen if max_items is None else seen[:max_items]
                items = [SceneItem(labels[r[1]], perms[r[1]], None, r[3], r[2]) for r in kept]
                assert scenes.strings[scenes.string_index[cell]] == scene_string(items, include_tags, max_items)
