"""Particle weights in log space: normalization, ESS and the spread by hand, and the weight cache."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.filter.particles import (
    ParticleSet,
    effective_sample_size,
    log_normalize,
    normalized_weights,
    weighted_median_spread,
)


def test_log_normalize_known_answer_and_huge_values() -> None:
    out = log_normalize(np.log(np.array([1.0, 3.0])))
    assert np.exp(out) == pytest.approx([0.25, 0.75])
    # 1e4 apart in log space: exp() of the raw values overflows, logsumexp does not
    assert normalized_weights(np.array([1e4, 0.0])) == pytest.approx([1.0, 0.0])


@pytest.mark.parametrize("bad", [[-np.inf, -np.inf], [np.nan, 0.0], [np.inf, 0.0]])
def test_degenerate_log_weights_become_uniform(bad: list[float]) -> None:
    assert normalized_weights(np.array(bad)) == pytest.approx([0.5, 0.5])


def test_effective_sample_size_by_hand() -> None:
    assert effective_sample_size(np.full(4, 0.25)) == pytest.approx(4.0)
    assert effective_sample_size(np.array([0.5, 0.5, 0.0, 0.0])) == pytest.approx(2.0)
    assert effective_sample_size(np.array([1.0, 0.0])) == pytest.approx(1.0)


def test_spread_is_the_median_distance_from_the_coordinatewise_median() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 3.0, 0.0], [1.0, -4.0, 0.0]])
    # medians x = 1, y = 0; distances 1, 0, 1, 3, 4 -> median 1
    assert weighted_median_spread(poses) == pytest.approx(1.0)
    # all weight on the first three: weighted medians x = 1, y = 0; distances 1, 0, 1 -> 1
    assert weighted_median_spread(poses, np.array([1.0, 1.0, 1.0, 0.0, 0.0])) == pytest.approx(1.0)


def test_adding_a_likelihood_multiplies_the_weights_and_refreshes_the_cache() -> None:
    particles = ParticleSet.uniform_weights(np.zeros((3, 3)))
    assert particles.weights() == pytest.approx(np.full(3, 1.0 / 3.0))
    particles.add_log_likelihood(np.log(np.array([1.0, 2.0, 1.0])))
    assert particles.weights() == pytest.approx([0.25, 0.5, 0.25])
    assert math.fsum(np.exp(particles.log_weights)) == pytest.approx(1.0)
    particles.log_weights = np.log(np.array([0.6, 0.2, 0.2]))  # a new value drops the cached weights
    assert particles.weights() == pytest.approx([0.6, 0.2, 0.2])
