import numpy as np
import pytest

from vlmgloc.filter.particles import effective_sample_size, log_normalize, normalized_weights, weighted_median_spread
from vlmgloc.filter.resampling import low_variance_resample


def test_counts_are_floor_or_ceil_of_n_times_weight():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.random(37) ** 3
        w /= w.sum()
        n = int(rng.integers(10, 500))
        counts = np.bincount(low_variance_resample(w, n, rng), minlength=len(w))
        assert counts.sum() == n
        assert np.all(counts >= np.floor(n * w) - 1e-9) and np.all(counts <= np.ceil(n * w) + 1e-9)


def test_uniform_weights_pick_each_once_and_zero_weights_never():
    idx = low_variance_resample(np.full(10, 0.1), 10, np.random.default_rng(1))
    assert np.array_equal(idx, np.arange(10))
    w = np.array([0.0, 0.5, 0.0, 0.5, 0.0])
    idx = low_variance_resample(w, 1000, np.random.default_rng(2))
    assert set(np.unique(idx)) == {1, 3} and np.count_nonzero(idx == 1) == 500


def test_same_seed_same_indices():
    w = np.random.default_rng(3).random(100)
    a = low_variance_resample(w / w.sum(), 250, np.random.default_rng(9))
    b = low_variance_resample(w / w.sum(), 250, np.random.default_rng(9))
    assert np.array_equal(a, b) and np.all(np.diff(a) >= 0)


def test_log_weights_and_ess():
    log_w = np.log(np.array([1.0, 1.0, 2.0])) + 1000.0  # large offsets must not overflow
    assert normalized_weights(log_w) == pytest.approx([0.25, 0.25, 0.5])
    assert np.exp(log_normalize(log_w)).sum() == pytest.approx(1.0)
    assert effective_sample_size(np.full(8, 0.125)) == pytest.approx(8.0)
    assert effective_sample_size(np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    assert effective_sample_size(np.array([0.25, 0.25, 0.5])) == pytest.approx(1 / 0.375)


def test_median_spread_of_a_known_cloud():
    poses = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [100, 0, 0]], dtype=float)
    # median x = 2; distances 2, 1, 0, 1, 98 -> median 1 (the outlier does not matter).
    assert weighted_median_spread(poses, np.full(5, 0.2)) == pytest.approx(1.0)


def test_the_cdf_walk_equals_searchsorted():
    """The compiled walk gives numpy's searchsorted answer for the same pointers, zeros and all."""
    rng = np.random.default_rng(11)
    for trial in range(300):
        size = int(rng.integers(1, 400))
        w = rng.random(size) ** int(rng.integers(1, 20))
        if trial % 3 == 0:
            w[rng.random(size) < 0.6] = 0.0
            w[-1] += 1e-3
        n = int(rng.integers(1, 600))
        seed = int(rng.integers(0, 2**31))
        cdf = np.cumsum(w)
        cdf /= cdf[-1]
        pointers = (np.random.default_rng(seed).random() + np.arange(n)) / n
        expected = np.minimum(np.searchsorted(cdf, pointers, side="right"), size - 1)
        np.testing.assert_array_equal(low_variance_resample(w, n, np.random.default_rng(seed)), expected)


def test_normalizing_degenerate_log_weights_gives_uniform_weights():
    for bad in ([-np.inf, -np.inf, -np.inf], [0.0, np.nan, 1.0], [0.0, np.inf, 1.0]):
        np.testing.assert_allclose(normalized_weights(np.array(bad)), np.full(3, 1 / 3))
        np.testing.assert_allclose(log_normalize(np.array(bad)), np.full(3, -np.log(3)))
    # a particle at -inf keeps zero weight while the others are normalized
    np.testing.assert_allclose(normalized_weights(np.array([0.0, -np.inf, np.log(3.0)])), [0.25, 0.0, 0.75])


def test_adding_a_log_likelihood_renormalizes_and_caches_the_linear_weights():
    from vlmgloc.filter.particles import ParticleSet

    particles = ParticleSet.uniform_weights(np.zeros((4, 3)))
    particles.add_log_likelihood(np.log(np.array([1.0, 2.0, 3.0, 4.0])))
    np.testing.assert_allclose(particles.weights(), [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(np.exp(particles.log_weights), [0.1, 0.2, 0.3, 0.4])
    particles.add_log_likelihood(np.array([0.0, 0.0, 0.0, -np.inf]))
    np.testing.assert_allclose(particles.weights(), [1 / 6, 2 / 6, 3 / 6, 0.0])
