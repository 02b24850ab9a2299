import numpy as np
import pytest

from tests.filter import world
from vlmgloc.config import FcsConfig, RangeModelConfig, SemanticFilterConfig
from vlmgloc.filter.proposal import build_proposal, sample_proposal
from vlmgloc.filter.range_model import LikelihoodField, PreparedScan
from vlmgloc.filter.semantic_model import SemanticQuery, class_vector_log_likelihood


@pytest.fixture(scope="module")
def setting():
    occupancy = world.build_map()
    encoder = world.HashingEncoder()
    return occupancy, encoder, world.build_semantic_map(occupancy, encoder)


def test_class_vector_likelihood_hand_worked():
    cfg = FcsConfig(sigma_count=1.0, sigma_distance_m=2.0, sigma_angle_rad=0.5, presence_penalty=1.5, weight=2.0)
    query = np.array([[2, 3.0, 0.2], [0, 0.0, 0.0], [1, np.nan, -0.1]])
    maps = np.array(
        [
            [[2, 4.0, 0.0], [0, 0.0, 0.0], [1, 9.0, 0.4]],  # counts equal; d err 1 (class 0), class 2 depth unknown
            [[1, 3.0, 0.2], [1, 2.0, 0.0], [0, 0.0, 0.0]],  # count errs 1, 1, 1; class 1 and 2 presence mismatch
        ]
    )
    got = class_vector_log_likelihood(query, maps, cfg)
    first = -(1.0**2) / (2 * 4.0) - (0.2**2) / (2 * 0.25) - (0.5**2) / (2 * 0.25)
    second = -3 / 2.0 - 2 * 1.5
    assert got == pytest.approx([2 * first, 2 * second])


def test_semantic_log_likelihood_is_tau_times_cosine(setting):
    occupancy, encoder, smap = setting
    truth = np.array([[5.0, 1.2, 0.0]])
    text = world.scene_texts(occupancy, truth)[0]
    query = SemanticQuery(smap, encoder.encode([text])[0])
    poses = np.array([[5.0, 1.2, 0.0], [14.0, 8.0, 1.5], [-5.0, -5.0, 0.0]])
    cos = smap.similarity(query.embedding, poses)
    assert query.log_likelihood(poses, 10.0, 1.0) == pytest.approx(10.0 * cos)
    assert cos[2] == 0.0 and query.best_score == pytest.approx(1.0, abs=1e-6)


def test_proposal_weights_are_as_sharp_as_the_likelihood(setting):
    occupancy, encoder, smap = setting
    emb = encoder.encode([world.scene_texts(occupancy, np.array([[1.5, 1.2, 0.0]]))[0]])[0]
    sharp = build_proposal(smap, emb, SemanticFilterConfig())
    assert sharp.weights.sum() == pytest.approx(1.0) and len(sharp.weights) == 400
    ratio_sharp = sharp.weights.max() / sharp.weights.min()
    assert ratio_sharp == pytest.approx(np.exp(10.0 * (sharp.scores.max() - sharp.scores.min())), rel=1e-5)
    samples = sample_proposal(sharp, 2000, SemanticFilterConfig(), np.random.default_rng(0), occupancy)
    assert occupancy.is_free(samples[:, :2]).all()
    top_means = sharp.means[sharp.scores >= sharp.scores.max() - 1e-6]
    d = np.min(
        np.hypot(samples[:, None, 0] - top_means[None, :, 0], samples[:, None, 1] - top_means[None, :, 1]), axis=1
    )
    assert np.mean(d < 1.0) > 0.9


def test_rerank_moves_mass_to_the_candidate_the_scan_fits(setting):
    occupancy, encoder, smap = setting
    truth = np.array([7.6, 2.6, np.pi / 2])
    emb = encoder.encode(world.scene_texts(occupancy, truth[None]))[0]
    angles = np.linspace(-np.pi, np.pi, 120, endpoint=False)
    scan = PreparedScan.from_arrays(occupancy.raycast(truth, angles, 8.0), angles, 8.0, max_beams=60)
    field = LikelihoodField(occupancy, RangeModelConfig())
    cfg = SemanticFilterConfig(range_mode="rerank", rerank_top_k=10)
    plain = build_proposal(smap, emb, cfg)
    reranked = build_proposal(smap, emb, cfg, lambda poses: field.evaluate(poses, scan).log_likelihood)
    # the ten best cells all read like the truth (tied cosines), so semantics alone splits their mass evenly;
    # the scan gives nearly all of it to the one whose cell pose (refined within the cell) fits best.
    top = slice(0, 10)
    assert np.ptp(plain.weights[top]) < 1e-9
    best = int(np.argmax(field.evaluate(reranked.means[top], scan).log_likelihood))
    assert reranked.weights[best] > 0.9 * reranked.weights[top].sum()
    assert reranked.weights[10:] / reranked.weights[10:].sum() == pytest.approx(
        plain.weights[10:] / plain.weights[10:].sum()
    )
    moved = np.hypot(*(reranked.means[top, :2] - plain.means[top, :2]).T)
    assert np.all(moved <= 0.5 * np.sqrt(2) / 3 * 2 + 1e-9) and moved.max() > 0
