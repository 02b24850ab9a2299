import numpy as np
import pytest

from vlmgloc.config import EstimateConfig
from vlmgloc.filter.estimate import dominant_mode, estimate_from_particles, publishable, weighted_dbscan


def two_modes(rng, heavy_share=0.65):
    a = np.column_stack([rng.normal(2.0, 0.2, 600), rng.normal(2.0, 0.2, 600), rng.normal(0.0, 0.05, 600)])
    # mode B sits across the +-pi seam: its circular mean is pi, its arithmetic mean would be ~0.
    b_theta = np.pi + rng.normal(0.0, 0.05, 400)
    b = np.column_stack([rng.normal(8.0, 0.2, 400), rng.normal(5.0, 0.2, 400), np.angle(np.exp(1j * b_theta))])
    poses = np.vstack([a, b])
    w = np.concatenate([np.full(600, (1 - heavy_share) / 600), np.full(400, heavy_share / 400)])
    return poses, w


def test_heavier_mode_wins_not_the_bigger_one_nor_the_global_mean():
    poses, w = two_modes(np.random.default_rng(0))
    est = estimate_from_particles(poses, w, EstimateConfig())
    assert est.pose is not None
    assert est.pose[:2] == pytest.approx([8.0, 5.0], abs=0.1)
    assert abs(np.angle(np.exp(1j * (est.pose[2] - np.pi)))) < 0.05
    assert est.mode_weight == pytest.approx(0.65, abs=0.02)
    assert est.n_particles == 1000
    # the other mode holds 0.35 against 0.65: the cloud has not decided, so it is not converged
    assert est.competing_weight == pytest.approx(0.35, abs=0.02) and not est.converged
    poses, w = two_modes(np.random.default_rng(1), heavy_share=0.3)
    assert estimate_from_particles(poses, w, EstimateConfig()).pose[:2] == pytest.approx([2.0, 2.0], abs=0.1)


def test_spread_is_weighted_rms_of_the_mode():
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.normal(0, 0.3, 2000), rng.normal(0, 0.3, 2000), np.zeros(2000)])
    w = np.full(2000, 1 / 2000)
    mode = dominant_mode(poses, w, EstimateConfig(top_weight_fraction=1.0))
    mean = poses[:, :2].mean(axis=0)
    assert mode.spread_m == pytest.approx(np.sqrt(np.mean(np.sum((poses[:, :2] - mean) ** 2, axis=1))), rel=1e-6)
    assert mode.weight == pytest.approx(1.0)


def test_no_pose_for_a_uniform_cloud_and_not_converged_for_a_loose_mode():
    rng = np.random.default_rng(3)
    uniform = np.column_stack([rng.uniform(0, 40, 1500), rng.uniform(0, 40, 1500), rng.uniform(-np.pi, np.pi, 1500)])
    est = estimate_from_particles(uniform, np.full(1500, 1 / 1500), EstimateConfig())
    assert est.pose is None and not est.converged and est.spread_m == np.inf
    loose = np.column_stack([rng.normal(5, 1.2, 1500), rng.normal(5, 1.2, 1500), rng.normal(0, 0.1, 1500)])
    est = estimate_from_particles(loose, np.full(1500, 1 / 1500), EstimateConfig(min_mode_weight=0.1))
    assert est.pose is not None and not est.converged


def test_weighted_dbscan_labels():
    features = np.array(
        [[0.0, 0, 0, 0], [0.5, 0, 0, 0], [0.9, 0, 0, 0], [5.0, 0, 0, 0], [5.4, 0, 0, 0], [20.0, 0, 0, 0]]
    )
    weights = np.array([0.2, 0.2, 0.01, 0.25, 0.25, 0.09])
    labels = weighted_dbscan(features, weights, eps=1.0, min_weight=0.3)
    # points 0, 1 are cores (0.4 in their balls), 2 is a border point of their cluster, 3-4 a second cluster,
    # 5 is noise (0.09 < 0.3).
    assert labels[0] == labels[1] == labels[2] != labels[3] == labels[4]
    assert labels[5] == -1 and labels.max() == 1


def reference_dbscan(features, weights, eps, min_weight):
    """Weighted DBSCAN from a full distance matrix: seeds in index order, border points to the first
    cluster that reaches them (what the grid kernel must reproduce exactly)."""
    near = np.linalg.norm(features[:, None, :] - features[None, :, :], axis=2) <= eps
    core = near.astype(float) @ weights >= min_weight
    labels = np.full(len(features), -1)
    cluster = 0
    for seed in range(len(features)):
        if labels[seed] != -1 or not core[seed]:
            continue
        labels[seed], stack = cluster, [seed]
        while stack:
            fresh = np.flatnonzero(near[stack.pop()] & (labels == -1))
            labels[fresh] = cluster
            stack.extend(int(j) for j in fresh if core[j])
        cluster += 1
    return labels


@pytest.mark.parametrize("layout", ["spread", "clusters", "one_block", "on_cell_edges"])
def test_grid_dbscan_equals_the_full_distance_matrix(layout):
    rng = np.random.default_rng({"spread": 0, "clusters": 1, "one_block": 2, "on_cell_edges": 3}[layout])
    for _ in range(40):
        n = int(rng.integers(1, 300))
        if layout == "spread":  # many grid cells, hash buckets shared by several cells
            xy = rng.uniform(0, 60, (n, 2))
        elif layout == "clusters":
            centres = rng.uniform(0, 20, (4, 2))
            xy = centres[rng.integers(0, 4, n)] + rng.normal(0, 0.6, (n, 2))
        elif layout == "one_block":  # all within 3 x 3 cells: the dense path
            xy = rng.uniform(0, 2.5, (n, 2))
        else:  # exactly eps apart along the grid lines
            xy = rng.integers(0, 8, (n, 2)).astype(float)
        features = np.column_stack([xy, rng.uniform(-0.3, 0.3, (n, 2))])
        weights = rng.random(n)
        weights /= weights.sum()
        min_weight = float(rng.uniform(0.005, 0.1))
        np.testing.assert_array_equal(
            weighted_dbscan(features, weights, 1.0, min_weight), reference_dbscan(features, weights, 1.0, min_weight)
        )


def reference_mode(poses, weights, config):
    """Steps 1-4 of vlmgloc.filter.estimate written plainly (sorts, a distance matrix): the pose,
    weight and member count the compiled estimate must give when no two weights are equal."""
    w = weights / weights.sum()
    order = np.argsort(-w)
    keep = np.sort(order[: int(np.searchsorted(np.cumsum(w[order]), config.top_weight_fraction)) + 1])
    p, w = poses[keep], w[keep]
    cell = 0.25 * config.dbscan_eps
    keys = np.column_stack(
        [
            ((p[:, 0] - p[:, 0].min()) / cell).astype(int),
            ((p[:, 1] - p[:, 1].min()) / cell).astype(int),
            (np.mod(p[:, 2], 2 * np.pi) / (2 * np.pi / 24)).astype(int),
        ]
    )
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.ravel()
    s = config.heading_scale_m
    unit = np.column_stack([p[:, :2], s * np.cos(p[:, 2]), s * np.sin(p[:, 2])])
    voxel_weight = np.bincount(group, weights=w)
    features = np.column_stack([np.bincount(group, weights=w * unit[:, c]) for c in range(4)]) / voxel_weight[:, None]
    if len(voxel_weight) > config.max_cluster_points:
        by_weight = np.argsort(-voxel_weight, kind="stable")
        ranks = np.arange(config.max_cluster_points) * (len(voxel_weight) - 1) // (config.max_cluster_points - 1)
        clustered = by_weight[ranks]
    else:
        clustered = np.arange(len(voxel_weight))
    cw = voxel_weight[clustered]
    labels = reference_dbscan(features[clustered], cw / cw.sum(), config.dbscan_eps, config.dbscan_min_weight)
    if labels.max() < 0:
        return None
    best = np.argmax(np.bincount(labels[labels >= 0], weights=cw[labels >= 0]))
    members = np.isin(group, clustered[labels == best])
    mw = w[members]
    heading = np.arctan2(np.sum(mw * np.sin(p[members, 2])), np.sum(mw * np.cos(p[members, 2])))
    return np.append(np.average(p[members, :2], axis=0, weights=mw), heading), mw.sum(), int(members.sum())


@pytest.mark.parametrize("cloud", ["converged", "two_modes", "spread_thinned"])
def test_compiled_estimate_equals_the_plain_steps(cloud):
    rng = np.random.default_rng(7)
    config = EstimateConfig()
    for _ in range(15):
        n = int(rng.integers(200, 1500))
        if cloud == "converged":
            poses = np.column_stack([rng.normal(4, 0.3, n), rng.normal(3, 0.3, n), rng.normal(3.0, 0.2, n)])
        elif cloud == "two_modes":
            poses, _ = two_modes(rng)
            n = len(poses)
        else:  # more voxels than max_cluster_points: the heaviest are thinned by a stride
            poses = np.column_stack([rng.uniform(0, 30, n), rng.uniform(0, 20, n), rng.uniform(-np.pi, np.pi, n)])
            poses[: n // 3, :2] = rng.normal(10, 0.4, (n // 3, 2))
        poses[:, 2] = np.angle(np.exp(1j * poses[:, 2]))
        weights = rng.random(n) ** 3  # no ties, so the kept set and every order are unambiguous
        mode = dominant_mode(poses, weights / weights.sum(), config)
        expected = reference_mode(poses, weights, config)
        if expected is None:
            assert mode is None
            continue
        pose, weight, members = expected
        assert mode is not None and mode.members == members
        np.testing.assert_allclose(mode.pose, pose, atol=1e-9)
        assert mode.weight == pytest.approx(weight, abs=1e-12)


def test_weights_that_do_not_sum_to_a_positive_number_give_no_mode():
    poses = np.zeros((5, 3))
    for weights in (np.zeros(5), np.full(5, np.nan), np.array([0.5, np.nan, 0.1, 0.1, 0.3])):
        assert dominant_mode(poses, weights, EstimateConfig()) is None


def test_a_pose_is_publishable_only_while_its_mode_leads_the_competitor_by_min_mode_lead():
    # 0.65 against 0.35 leads by a factor 1.86: publishable without a lead rule (0, the paper presets), not at 2;
    # 0.8 against
    # 0.2 (a factor 4) is; a converged estimate always is (its competitor holds at most 0.1 of its weight)
    poses, w = two_modes(np.random.default_rng(0))
    undecided = estimate_from_particles(poses, w, EstimateConfig())
    assert undecided.pose is not None and publishable(undecided, EstimateConfig(min_mode_lead=0.0))
    assert not publishable(undecided, EstimateConfig(min_mode_lead=2.0))
    poses, w = two_modes(np.random.default_rng(0), heavy_share=0.8)
    assert publishable(estimate_from_particles(poses, w, EstimateConfig()), EstimateConfig(min_mode_lead=2.0))
    rng = np.random.default_rng(4)
    tight = np.column_stack([rng.normal(3, 0.1, 500), rng.normal(3, 0.1, 500), rng.normal(0, 0.02, 500)])
    single = estimate_from_particles(tight, np.full(500, 1 / 500), EstimateConfig())
    assert single.converged and publishable(single, EstimateConfig(min_mode_lead=9.0))
