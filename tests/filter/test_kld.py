import math

import numpy as np
import pytest

from vlmgloc.config import ParticleFilterConfig
from vlmgloc.filter.kld import kld_bound, kld_sample_size, occupied_bins, upper_normal_quantile


def test_upper_quantile_is_the_real_one_not_nav2s():
    assert upper_normal_quantile(0.01) == pytest.approx(2.3263, abs=1e-4)
    assert upper_normal_quantile(0.05) == pytest.approx(1.6449, abs=1e-4)


@pytest.mark.parametrize(
    ("k", "expected"),
    [
        (1, 1),
        # k=2: 1/(2*0.05) * (1 - 2/9 + sqrt(2/9) * 2.3263)^3 = 10 * 1.87444^3 = 65.86
        (2, 66),
        # k=10: 90 * (1 - 2/81 + sqrt(2/81) * 2.3263)^3 = 90 * 1.34086^3 = 216.96
        (10, 217),
        # k=100: 990 * (1 - 2/891 + sqrt(2/891) * 2.3263)^3 = 990 * 1.10797^3 = 1346.5
        (100, 1347),
    ],
)
def test_kld_bound_worked_values(k, expected):
    assert kld_bound(k, 0.05, 0.01) == expected


def test_kld_bound_with_nav2s_quirk_would_differ():
    a = 2.0 / 9.0
    quirk = math.ceil(10 * (1 - a + math.sqrt(a) * 0.99) ** 3)  # pf_z fed 0.99 instead of z(0.99)
    assert quirk == 20 and kld_bound(2, 0.05, 0.01) == 66


def test_occupied_bins_and_clamped_sample_size():
    poses = np.array(
        [[0.1, 0.1, 0.05], [0.2, 0.3, 0.1], [0.7, 0.1, 0.05], [0.1, 0.1, np.pi], [0.1, 0.1, -np.pi + 0.01]]
    )
    # bins (0.5 m, 10 deg): (0,0,0) x2, (1,0,0), (0,0,18), (0,0,18) -> 3
    assert occupied_bins(poses, 0.5, math.radians(10)) == 3
    cfg = ParticleFilterConfig()
    assert kld_sample_size(poses, cfg) == cfg.min_particles
    spread = np.random.default_rng(0).uniform([-50, -50, -np.pi], [50, 50, np.pi], size=(3000, 3))
    assert kld_sample_size(spread, cfg) == cfg.max_particles


def test_hashed_bin_count_equals_counting_distinct_bins():
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(1, 2000))
        scale = 10 ** rng.uniform(-2, 2)
        poses = np.column_stack([rng.normal(-3, scale, n), rng.normal(2, scale, n), rng.uniform(-7, 7, n)])
        if trial % 2:
            poses = np.round(poses, 1)  # many particles share a bin
        bins = np.column_stack(
            [
                np.floor(poses[:, 0] / 0.5),
                np.floor(poses[:, 1] / 0.5),
                np.floor(np.mod(poses[:, 2], 2 * np.pi) / math.radians(10)),
            ]
        )
        assert occupied_bins(poses, 0.5, math.radians(10)) == len(np.unique(bins, axis=0))
    assert occupied_bins(np.zeros((0, 3)), 0.5, 0.1) == 0
