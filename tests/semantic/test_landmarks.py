"""Landmark fusion on a hand-built world with known object positions."""

from __future__ import annotations

import numpy as np
import pytest

from tests.semantic.worlds import CAMERA, OBJECTS, mapping_frames
from vlmgloc.config import PerceptionConfig, SemanticMapConfig
from vlmgloc.semantic.detections import Detections, detections_from_frames
from vlmgloc.semantic.landmarks import fuse_detections, fuse_detections_with_members, label_similarity, run_indices


def test_label_similarity():
    assert label_similarity("black mesh office chair", "Black mesh office chairs") == 1.0
    assert label_similarity("[Quasi-Static] red chair", "red chair") == 1.0
    assert label_similarity("black office chair", "black mesh office chair with wheels") == pytest.approx(2 * 3 / 8)
    assert label_similarity("yellow cabinet", "wooden door") == 0.0
    assert label_similarity("", "chair") == 0.0


def test_fusion_recovers_known_objects():
    frames = mapping_frames(np.random.default_rng(1))
    det = detections_from_frames(frames, CAMERA, "lab", PerceptionConfig())
    landmarks = fuse_detections(det, SemanticMapConfig(min_observations=3))
    assert len(landmarks) == len(OBJECTS)  # the poster (2 sightings) is dropped
    for name, (x, y, perm, variants) in OBJECTS.items():
        dist = [np.hypot(lm.x - x, lm.y - y) for lm in landmarks]
        lm = landmarks[int(np.argmin(dist))]
        assert min(dist) < 0.2, name
        assert set(lm.variants) == set(variants), name  # every variant kept, none of a neighbour's
        assert lm.label in variants and lm.perm == perm
        assert sum(lm.variant_counts) >= lm.n_observations >= 3
    classes = sorted(lm.cls or "" for lm in landmarks)
    assert classes.count("chair") == 2 and "cabinet" in classes and "desk" in classes and "door" in classes
    assert [lm.id for lm in landmarks] == list(range(len(landmarks)))


def test_min_observations_counts_frames_not_passes():
    det = Detections(
        np.array([[1.0, 1.0], [1.05, 1.0], [1.0, 1.02]]),
        ["red chair", "red chair", "red chair"],
        ["QS", "QS", "S"],
        ["chair"] * 3,
        np.array([0, 0, 1]),
        np.array([0, 1, 0]),
    )
    assert fuse_detections(det, SemanticMapConfig(min_observations=3)) == []
    (lm,) = fuse_detections(det, SemanticMapConfig(min_observations=2))
    assert lm.n_observations == 2 and lm.variant_counts == [3] and lm.perm == "QS"
    assert lm.x == pytest.approx(1.05 / 3 + 2 / 3) and lm.y == pytest.approx(3.02 / 3)


def test_medoid_is_the_central_variant():
    texts = ["black mesh office chair", "black office chair", "black mesh office chair with wheels", "chair"]
    det = Detections(np.zeros((4, 2)), texts, ["QS"] * 4, ["chair"] * 4, np.arange(4), np.zeros(4, dtype=np.int64))
    (lm,) = fuse_detections(det, SemanticMapConfig(min_observations=1, label_similarity=0.3))
    assert lm.label == "black mesh office chair"
    assert sorted(lm.variants) == sorted(texts)


def _sightings(
    points: list[tuple[float, float, int]], width: float, label: str = "white window with blinds", first_frame: int = 0
) -> Detections:
    """``n`` detections at each (x, y) in their own frames, all of one label and box width."""
    xy = np.array([(x, y) for x, y, n in points for _ in range(n)], dtype=np.float64)
    n = xy.shape[0]
    return Detections(
        xy,
        [label] * n,
        ["S"] * n,
        ["window"] * n,
        np.arange(first_frame, first_frame + n),
        np.zeros(n, dtype=np.int64),
        "lab",
        widths=np.full(n, width),
    )


def test_wide_object_is_one_landmark_by_extent():
    """A 2 m window: a main cluster at its centre, clipped views 0.9 m along it and background-depth
    readings up to 1.2 m behind it (minor clusters within 1 m + 0.75 m) are one landmark. The sparse
    readings in between link them into one label group, which average linkage alone cuts apart."""
    det = _sightings([(5.0, 5.0, 40), (5.45, 5.0, 1), (5.9, 5.0, 8), (5.0, 5.6, 1), (5.0, 6.2, 4)], width=2.0)
    cfg = SemanticMapConfig(min_observations=3, merge_by_extent=True)
    split, _ = fuse_detections_with_members(det, cfg, merge_by_extent=False)
    assert len(split) == 3  # centre distance alone: three landmarks
    (lm,), member_of = fuse_detections_with_members(det, cfg)
    assert lm.n_observations == 54 and np.all(member_of == 0)
    # the robust centre: mean of the points within 0.75 m of the median (5, 5): the 40, (5.45, 5), (5, 5.6)
    assert lm.x == pytest.approx((41 * 5.0 + 5.45) / 42) and lm.y == pytest.approx((41 * 5.0 + 5.6) / 42)


def test_neighbours_of_similar_counts_stay_apart():
    """Two 0.6 m chairs 1.0 m apart, seen 30 and 20 times (one stray reading between links them into one
    label group): neither is minor, so they stay two."""
    det = _sightings([(1.0, 1.0, 30), (1.5, 1.0, 1), (2.0, 1.0, 20)], width=0.6, label="black office chair")
    landmarks, member_of = fuse_detections_with_members(
        det, SemanticMapConfig(min_observations=3, merge_by_extent=True)
    )
    assert sorted(lm.n_observations for lm in landmarks) == [20, 31]
    assert set(member_of[:30].tolist()).isdisjoint(member_of[31:].tolist())
    # a chair seen 5 times beside one seen 30 times (<= 20 %) within half width + radius is its satellite
    det = _sightings([(1.0, 1.0, 30), (1.5, 1.0, 1), (2.0, 1.0, 5)], width=0.6, label="black office chair")
    assert [
        lm.n_observations for lm in fuse_detections(det, SemanticMapConfig(min_observations=3, merge_by_extent=True))
    ] == [36]
    # ... but not beyond that reach (0.3 + 0.75 m)
    det = _sightings([(1.0, 1.0, 30), (1.6, 1.0, 1), (2.2, 1.0, 5)], width=0.6, label="black office chair")
    assert len(fuse_detections(det, SemanticMapConfig(min_observations=3, merge_by_extent=True))) == 2


def _reference_clusters(detections: Detections, group: np.ndarray, radius: float, merge: bool) -> np.ndarray:
    """The cluster numbering as fusion computed it before singleton groups were skipped: every group visited."""
    from vlmgloc.semantic.landmarks import _merge_by_extent, _split_component

    order = np.argsort(group, kind="stable")
    cluster = np.empty(group.shape[0], dtype=np.int64)
    n_clusters = 0
    for members in np.split(order, np.flatnonzero(np.diff(group[order])) + 1):
        sub = _split_component(detections.xy[members], radius) if members.size > 1 else np.zeros(1, np.int64)
        if merge and sub.max() > 0:
            sub = _merge_by_extent(
                detections.xy[members], detections.widths[members], detections.frames[members], sub, radius
            )
        cluster[members] = n_clusters + sub
        n_clusters += int(sub.max()) + 1
    return cluster


@pytest.mark.parametrize("merge", [False, True])
def test_clusters_of_groups_number_clusters_as_visiting_every_group(merge):
    """Groups of one detection interleaved with groups that split (and merge by extent) get the same
    cluster numbers as the visit of every group, so the landmarks and their order are unchanged."""
    from vlmgloc.semantic.landmarks import _clusters_of_groups

    rng = np.random.default_rng(5)
    n = 400
    centres = rng.uniform(0, 20, size=(60, 2))
    group = rng.integers(0, 60, size=n)
    xy = centres[group] + rng.normal(scale=0.6, size=(n, 2))
    group[rng.random(n) < 0.3] = -1
    singles = np.flatnonzero(group < 0)
    group[singles] = 60 + np.arange(singles.size)  # groups of one, numbered among the others
    group = np.unique(group, return_inverse=True)[1].ravel().astype(np.int64)
    det = Detections(
        xy,
        ["white shelf"] * n,
        [None] * n,
        [None] * n,
        rng.integers(0, 150, size=n),
        np.zeros(n, dtype=np.int64),
        "lab",
        widths=rng.uniform(0.2, 2.0, size=n),
    )
    cluster, n_clusters = _clusters_of_groups(det, group, int(group.max()) + 1, 0.75, merge)
    expected = _reference_clusters(det, group, 0.75, merge)
    np.testing.assert_array_equal(cluster, expected)
    assert n_clusters == int(expected.max()) + 1 and n_clusters > int(group.max()) + 1  # some groups split


def test_tile_pairs_are_query_pairs_once():
    """The tiled pair search gives every pair within the radius exactly once, across tile edges too
    (points on a lattice put many pairs exactly at the radius and on tile borders)."""
    from scipy.spatial import cKDTree

    from vlmgloc.semantic.landmarks import _tile_pairs

    rng = np.random.default_rng(11)
    lattice = np.stack(np.meshgrid(np.arange(0, 6, 0.5), np.arange(0, 6, 0.5)), axis=-1).reshape(-1, 2)
    xy = np.concatenate([rng.uniform(0, 12, size=(700, 2)), lattice, lattice[:5]])  # duplicates at distance 0
    expected = {tuple(p) for p in cKDTree(xy).query_pairs(0.5, output_type="ndarray").tolist()}
    blocks = list(_tile_pairs(xy, 0.5, 1.5, chunk=7))
    found = np.concatenate(blocks)
    assert len(blocks) > 20
    assert np.all(found[:, 0] < found[:, 1])
    assert len(found) == len(expected) and {tuple(p) for p in found.tolist()} == expected


def test_linked_groups_equal_components_of_all_links():
    """Linking one tile at a time and keeping a spanning forest per tile gives the connected components,
    and scipy's numbering of them, of the graph of every linked pair (the former single-pass fusion)."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from vlmgloc.semantic import landmarks as lm

    rng = np.random.default_rng(3)
    n = 3000
    labels = ["red chair", "blue chair", "red office chair", "white shelf", "oak desk", "window"]
    texts = [labels[i] for i in rng.integers(0, len(labels), size=n)]
    classes = [None if rng.random() < 0.5 else ["chair", "shelf"][int(rng.integers(0, 2))] for _ in range(n)]
    det = Detections(
        rng.uniform(0, 40, size=(n, 2)), texts, [None] * n, classes, np.arange(n), np.zeros(n, np.int64), "lab"
    )
    cfg = SemanticMapConfig(fusion_radius_m=0.75)
    unique, text_id = np.unique(np.asarray(texts, dtype=object), return_inverse=True)
    tokens = lm._token_matrix([str(t) for t in unique])
    codes = {"chair": 0, "shelf": 1}
    cls_id = np.array([-1 if c is None else codes[c] for c in classes], dtype=np.int64)
    text_id = text_id.ravel().astype(np.int64)

    pairs = cKDTree(det.xy).query_pairs(0.75, output_type="ndarray").astype(np.int64)
    links = pairs[lm._linked_mask(pairs, text_id, tokens, cls_id, "lab", cfg)]
    graph = sparse.coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    n_expected, expected = connected_components(graph, directed=False)

    n_groups, group = lm._linked_groups(det, text_id, tokens, cls_id, cfg)
    assert 0 < len(links) < len(pairs)  # the label and class gates drop some pairs
    assert n_groups == n_expected < n
    np.testing.assert_array_equal(group, expected)


def _without_camera_range(root):
    """The dataset's camera as a dataset that states no max_range_m has it."""
    import yaml

    path = root / "dataset.yaml"
    data = yaml.safe_load(path.read_text())
    del data["camera"]["max_range_m"]
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def test_mapping_keeps_what_the_maps_raycast_can_see(tmp_path):
    """One range for one thing: detections are cut where the semantic map's visibility raycast stops
    (here the config's default, the camera stating none), not at the contract's 10 m default."""
    from collections import Counter

    from tests.semantic.worlds import write_dataset
    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import HashingEncoder
    from vlmgloc.semantic.landmarks import build_landmarks

    root = write_dataset(tmp_path / "room", np.random.default_rng(7))
    _without_camera_range(root)
    dataset = Dataset.open(root)
    config = preset("lab", semantic_map={"heading_bins": 8, "default_max_range_m": 2.5, "min_observations": 2})
    frames = list(dataset.mapping_sequences()[0].frames())
    skipped: Counter[str] = Counter()
    near = detections_from_frames(frames, dataset.camera, "lab", config.perception, max_range_m=2.5, skipped=skipped)
    anywhere = detections_from_frames(frames, dataset.camera, "lab", config.perception)
    assert skipped["beyond the visibility range"] > 0 and len(near) < len(anywhere)
    landmarks = build_landmarks(dataset, config.perception, config.semantic_map)
    assert [(lm.x, lm.y, lm.label) for lm in landmarks] == [
        (lm.x, lm.y, lm.label) for lm in fuse_detections(near, config.semantic_map)
    ]
    built = build_semantic_map(dataset, config, HashingEncoder(), progress=False)
    assert built.visibility is not None and built.visibility.max_range_m == 2.5
    assert built.visibility.range_source == "default"


@pytest.mark.parametrize("min_members", [1, 4, 8, 25, 60])
def test_eligible_keeps_the_landmarks_of_the_full_fusion_that_meet_it(min_members):
    """An ``eligible`` rule (here: at least ``min_members`` detections, a count that only grows with the
    members) gives exactly the full fusion's landmarks that meet it, in the same order, with the same members;
    groups it rejects are not split (two chairs of 31 and 20 sightings linked into one group of 51)."""
    frames = mapping_frames(np.random.default_rng(3))
    world = detections_from_frames(frames, CAMERA, "lab", PerceptionConfig())
    chairs = _sightings([(9.0, 9.0, 30), (9.5, 9.0, 1), (10.0, 9.0, 20)], 0.6, "black office chair", 10_000)
    det = Detections.concatenate([world, chairs], "lab")
    cfg = SemanticMapConfig(min_observations=3, merge_by_extent=True)
    full, full_member_of = fuse_detections_with_members(det, cfg)
    sizes = np.bincount(full_member_of[full_member_of >= 0], minlength=len(full))
    kept = [k for k in range(len(full)) if sizes[k] >= min_members]
    calls: list[int] = []

    def eligible(label: np.ndarray, n_labels: int) -> np.ndarray:
        calls.append(n_labels)
        return np.bincount(label, minlength=n_labels) >= min_members

    landmarks, member_of = fuse_detections_with_members(det, cfg, eligible=eligible)
    assert len(calls) == 2  # asked of the groups, then of the clusters
    assert [lm.to_dict() | {"id": 0} for lm in landmarks] == [full[k].to_dict() | {"id": 0} for k in kept]
    assert [lm.id for lm in landmarks] == list(range(len(landmarks)))
    renumber = np.full(len(full) + 1, -1)
    renumber[kept] = np.arange(len(kept))
    np.testing.assert_array_equal(member_of, renumber[full_member_of])
    chair_sizes = sorted(lm.n_observations for lm in landmarks if lm.label == "black office chair")
    assert chair_sizes == {1: [20, 31], 4: [20, 31], 8: [20, 31], 25: [31], 60: []}[min_members]


def test_run_indices_concatenates_the_runs_in_order():
    starts = np.array([5, 0, 9], dtype=np.int64)
    lengths = np.array([2, 3, 0], dtype=np.int64)
    np.testing.assert_array_equal(run_indices(starts, lengths), [5, 6, 0, 1, 2])
    assert run_indices(np.zeros(0, np.int64), np.zeros(0, np.int64)).size == 0
