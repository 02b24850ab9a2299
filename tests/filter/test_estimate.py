import numpy as np
import pytest

from vlmgloc.config import EstimateConfig
from vlmgloc.filter.estimate import dominant_mode, estimate_from_particles, weighted_dbscan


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
    assert est.converged and est.n_particles == 1000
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
