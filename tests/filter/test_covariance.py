"""The one pose covariance: a known answer worked out by hand, wrapped headings, the estimate carries it.

(Competing modes: tests/filter/test_confidence.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.config import preset
from vlmgloc.filter.covariance import mode_covariance
from vlmgloc.filter.vlm_gloc import make_localizer
from vlmgloc.maps import OccupancyMap


def test_mode_covariance_known_answer_and_wrapped_headings() -> None:
    center = np.array([1.0, 1.0, np.pi - 0.05])
    poses = np.array(
        [[0.9, 1.0, np.pi - 0.1], [1.1, 1.0, -np.pi + 0.1], [1.0, 1.2, np.pi], [1.0, 0.8, np.pi], [9.0, 9.0, 0.0]]
    )  # the last one is another mode, out of reach
    cov = mode_covariance(poses, np.array([0.25, 0.25, 0.25, 0.25, 10.0]), center, radius_m=1.0)
    assert cov is not None
    unbiased = 4.0 / 3.0  # four equal weights: effective sample size 4
    assert cov[0, 0] == pytest.approx(0.005 * unbiased) and cov[1, 1] == pytest.approx(0.02 * unbiased)
    assert cov[0, 1] == pytest.approx(0.0)
    # headings straddle +-pi: as differences to the centre they are -0.05, 0.15, 0.05, 0.05, and the
    # moment is taken about the reported pose (the centre), not about their mean
    assert cov[2, 2] == pytest.approx(np.mean(np.square([-0.05, 0.15, 0.05, 0.05])) * unbiased)
    assert mode_covariance(poses, np.ones(5), np.array([5.0, 5.0, 0.0]), radius_m=1.0) is None


def test_the_estimate_carries_the_covariance_of_its_mode() -> None:
    room = OccupancyMap.from_array(np.pad(np.zeros((20, 20), dtype=np.int8), 1, constant_values=100), 0.25)
    config = preset("lab", particles={"max_particles": 300, "min_particles": 100})
    localizer = make_localizer("amcl", room, None, config, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    localizer.particles.poses = np.column_stack(
        [2.5 + 0.05 * rng.standard_normal(300), 2.5 + 0.05 * rng.standard_normal(300), 0.02 * rng.standard_normal(300)]
    )
    estimate = localizer.step(np.zeros(3))
    assert estimate.pose is not None and estimate.covariance is not None
    expected = mode_covariance(
        localizer.particles.poses,
        localizer.particles.weights(),
        estimate.pose,
        config.estimate.dbscan_eps,
        floor_xy_m=config.estimate.covariance_floor_xy_m,
        floor_theta_rad=config.estimate.covariance_floor_theta_rad,
    )
    assert np.allclose(estimate.covariance, expected)
    assert np.all(np.linalg.eigvalsh(estimate.covariance) >= 0.0) and estimate.covariance[0, 0] < 0.01
