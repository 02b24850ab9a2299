"""The inverse semantic proposal on its own: mixture weights by hand, the rerank rule, sampling into free space."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.config import SemanticFilterConfig
from vlmgloc.filter.proposal import build_proposal, rerank_candidates, sample_proposal
from vlmgloc.maps import OccupancyMap


class TwoCellMap:
    """A semantic map with two pose cells whose top-K answer is fixed (scores 0.9 and 0.8)."""

    poses = np.array([[1.0, 1.0, 0.0], [3.0, 1.0, math.pi / 2]])

    def top_k(self, embedding: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return np.array([0, 1])[:k], np.array([0.9, 0.8], dtype=np.float32)[:k]


def test_mixture_weights_are_a_softmax_of_tau_times_cosine() -> None:
    config = SemanticFilterConfig(temperature=10.0, range_mode="reweight")
    mixture = build_proposal(TwoCellMap(), np.ones(4, dtype=np.float32), config)
    assert mixture is not None
    # exp(9) / (exp(9) + exp(8)) = 1 / (1 + e^-1)
    assert mixture.weights == pytest.approx([1.0 / (1.0 + math.exp(-1.0)), 1.0 / (1.0 + math.e)])
    assert np.allclose(mixture.means, TwoCellMap.poses) and mixture.scores == pytest.approx([0.9, 0.8])


def test_an_empty_query_gives_no_proposal() -> None:
    assert build_proposal(TwoCellMap(), np.zeros(4, dtype=np.float32), SemanticFilterConfig()) is None


def test_rerank_moves_each_candidate_to_its_best_pose_and_penalizes_worse_fits() -> None:
    config = SemanticFilterConfig(rerank_top_k=2, beta_rerank=2.0, rerank_xy_steps=3, rerank_heading_steps=1)
    means = np.array([[1.0, 1.0, 0.0], [3.0, 1.0, 0.0]])
    target = np.array([1.1, 0.9])  # the scan fits best near here; the second cell fits 1 unit worse

    def scorer(poses: np.ndarray) -> np.ndarray:
        near_first = poses[:, 0] < 2.0
        return -np.hypot(poses[:, 0] - target[0], poses[:, 1] - target[1]) * near_first - 1.0 * ~near_first

    logits = rerank_candidates(means, np.array([5.0, 5.0]), scorer, config, heading_bin_rad=0.2, cell_m=0.6)
    # trials across the 0.6 m cell in 3 steps per axis (offsets -0.2, 0, +0.2 m): the nearest lie 0.1 m off in x and y
    best_distance = min(
        math.hypot(1.0 + dx - 1.1, 1.0 + dy - 0.9) for dx in (-0.2, 0.0, 0.2) for dy in (-0.2, 0.0, 0.2)
    )
    assert best_distance == pytest.approx(math.sqrt(0.02))
    assert math.hypot(means[0, 0] - 1.1, means[0, 1] - 0.9) == pytest.approx(best_distance)
    # the best-fitting candidate keeps its logit; the other loses beta * (its score - the best score)
    assert logits[0] == pytest.approx(5.0)
    assert logits[1] == pytest.approx(5.0 + 2.0 * (-1.0 - (-best_distance)))


def test_samples_stay_in_free_space_and_follow_the_weights() -> None:
    grid = np.zeros((40, 40), dtype=np.int8)
    grid[:, 19:21] = 100  # a wall through the middle, x in [0.95, 1.05) m at 0.05 m cells
    room = OccupancyMap.from_array(np.pad(grid, 1, constant_values=100), 0.05)
    config = SemanticFilterConfig(seed_sigma_xy_m=0.3, seed_sigma_theta_rad=0.1, range_mode="reweight")
    mixture = build_proposal(TwoCellMap(), np.ones(4, dtype=np.float32), config)
    assert mixture is not None
    mixture.means = np.array([[0.5, 1.0, 0.0], [1.5, 1.0, math.pi]])  # one on each side of the wall
    samples = sample_proposal(mixture, 4000, config, np.random.default_rng(3), room)
    assert room.is_free(samples[:, :2]).all()
    share_left = float(np.mean(samples[:, 0] < 1.0))
    assert share_left == pytest.approx(mixture.weights[0], abs=0.03)
    again = sample_proposal(mixture, 4000, config, np.random.default_rng(3), room)
    assert np.array_equal(samples, again)  # same generator, same numbers
    assert np.all(np.abs(samples[:, 2]) <= math.pi)
