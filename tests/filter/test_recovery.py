"""Recovery's three parts on their own: the monitor's medians, the challenge's margin, Augmented MCL's rates."""

import math

import numpy as np
import pytest

from vlmgloc.config import AmclConfig, EstimateConfig, RecoveryConfig
from vlmgloc.filter.recovery import AugmentedMclMonitor, Challenge, SemanticRecoveryMonitor, candidate_groups


def test_the_monitor_asks_for_recovery_on_the_median_of_a_full_window_and_then_waits_out_the_cooldown():
    config = RecoveryConfig(window=3, semantic_drop=0.15, range_threshold=-2.5, cooldown=10)
    monitor = SemanticRecoveryMonitor(config)
    monitor.observe(0.9, -0.1)  # one odd description
    monitor.observe(0.0, -0.1)
    assert not monitor.should_recover(0)  # the window is not full yet
    monitor.observe(0.1, -0.1)
    assert not monitor.semantic_low  # median 0.1: one outlier does not decide
    monitor.observe(0.3, -0.1)
    assert not monitor.semantic_low  # (0.0, 0.1, 0.3): still a minority
    monitor.observe(0.4, -0.1)
    assert monitor.semantic_low and not monitor.range_low  # (0.1, 0.3, 0.4): a majority above 0.15
    assert monitor.should_recover(0)
    monitor.recovered(5)
    assert not monitor.should_recover(20)  # the windows restarted with the injection
    for gap in (0.3, 0.4, 0.2):
        monitor.observe(gap, -3.0)
    assert not monitor.should_recover(14)  # within the cooldown
    assert monitor.should_recover(15) and monitor.range_low


def test_a_mode_stays_disputed_through_the_challenges_it_survives_until_particles_enter():
    """The recovery window restarts at every challenge, so on its own it never fills while challenges
    keep losing; the dispute window keeps the mode's gaps until the cloud changes."""
    monitor = SemanticRecoveryMonitor(RecoveryConfig(window=3, dispute_window=4, dispute_gap=0.3))
    for gap in (0.5, 0.6):
        monitor.observe(gap, None)
    monitor.recovered(frame=10)  # a challenge starts (and loses): the recovery window restarts
    monitor.observe(0.2, None)
    assert not monitor.mode_disputed  # three of four gaps
    monitor.observe(0.4, None)
    assert not monitor.semantic_low  # its window holds two
    assert monitor.mode_disputed  # median of 0.5, 0.6, 0.2, 0.4 = 0.45 > 0.3
    monitor.observe(0.1, None)
    monitor.observe(0.1, None)
    assert not monitor.mode_disputed  # median of 0.2, 0.4, 0.1, 0.1 = 0.15
    for gap in (0.9, 0.9, 0.9):
        monitor.observe(gap, None)
    assert monitor.mode_disputed
    monitor.mode_replaced()
    assert not monitor.mode_disputed
    off = SemanticRecoveryMonitor(RecoveryConfig(dispute_window=1, dispute_gap=None))
    off.observe(5.0, None)
    assert not off.mode_disputed


def test_a_disabled_monitor_never_asks():
    monitor = SemanticRecoveryMonitor(RecoveryConfig(enabled=False, window=1))
    monitor.observe(1.0, -10.0)
    assert monitor.semantic_low and not monitor.should_recover(100)


def _log_mean_exp(values):
    return math.log(sum(math.exp(v) for v in values) / len(values))


def test_the_challenge_margin_is_the_best_place_s_marginal_likelihood_against_the_mode_s():
    """Worked by hand: place 0 holds candidates scoring (0.5, 2.0), then, reweighted, (1.0, -1.0);
    place 1 scores (-1, -1) twice; the mode's two particles, weighted 3:1, score (0, -2) then (0.5, 0.5)."""
    challenge = Challenge(np.zeros((4, 3)), np.array([0, 0, 1, 1]), RecoveryConfig(challenge_updates=2))
    mode_log_weights = np.log([0.75, 0.25])
    challenge.add(np.array([0.5, 2.0, -1.0, -1.0]), np.array([0.0, -2.0]), mode_log_weights, semantic=True)
    assert not challenge.decided
    challenge.add(np.array([1.0, -1.0, -1.0, -1.0]), np.array([0.5, 0.5]), mode_log_weights, semantic=True)
    w0 = np.exp([0.5, 2.0]) / np.exp([0.5, 2.0]).sum()
    place0 = _log_mean_exp([0.5, 2.0]) + math.log(w0[0] * math.e + w0[1] * math.exp(-1.0))
    mode = math.log(0.75 + 0.25 * math.exp(-2.0)) + 0.5
    assert challenge.evidence == pytest.approx([place0, -2.0])
    assert challenge.margin == pytest.approx(place0 - mode)
    assert challenge.decided and challenge.won == (place0 - mode >= challenge.config.challenge_log_ratio)


def test_a_place_as_spread_as_the_mode_is_not_beaten_or_favoured_by_its_lucky_members():
    """Both sides hold one particle at -1 and 99 at -3 per update: the margin is exactly zero, and one
    lucky path alone (a place of one) does not beat a mode whose every particle scores like it."""
    config = RecoveryConfig(challenge_updates=1, challenge_log_ratio=0.5)
    increments = np.concatenate([[-1.0], np.full(99, -3.0)])
    challenge = Challenge(np.zeros((100, 3)), np.zeros(100, dtype=np.int64), config)
    mode_log_weights = np.zeros(100)  # the cloud reweights its mode as the place reweights itself
    for _ in range(10):
        challenge.add(increments, increments, mode_log_weights, semantic=True)
        mode_log_weights = mode_log_weights + increments
    assert challenge.margin == pytest.approx(0.0)
    assert not challenge.won
    lucky = Challenge(np.zeros((1, 3)), np.zeros(1, dtype=np.int64), config)
    for _ in range(10):
        lucky.add(np.array([-1.0]), np.full(100, -1.0), np.zeros(100), semantic=True)
    assert lucky.margin == pytest.approx(0.0) and not lucky.won


def test_candidates_no_place_holds_move_along_but_cannot_win():
    config = RecoveryConfig(challenge_updates=1, challenge_log_ratio=0.5)
    challenge = Challenge(np.zeros((3, 3)), np.array([-1, 0, 0]), config)
    challenge.add(np.array([100.0, 0.0, 0.0]), np.array([0.0]), np.zeros(1), semantic=True)
    assert challenge.places == 1 and len(challenge.poses) == 3
    assert challenge.margin == pytest.approx(0.0) and not challenge.won
    assert Challenge(np.zeros((2, 3)), np.array([-1, -1]), config).margin == -math.inf


def test_a_place_resamples_within_itself_and_keeps_its_evidence():
    poses = np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)])
    challenge = Challenge(poses, np.array([1, 1, 1, 0, 0, 0]), RecoveryConfig(challenge_updates=3))
    assert np.array_equal(challenge.poses[:, 0], [3.0, 4.0, 5.0, 0.0, 1.0, 2.0])  # ordered by place
    challenge.add(np.array([0.0, 0.0, 0.0, 0.0, -30.0, -30.0]), np.zeros(1), np.zeros(1), semantic=False)
    evidence = challenge.evidence.copy()
    challenge.resample(np.random.default_rng(0))
    assert np.array_equal(challenge.evidence, evidence)
    # place 0 (poses 3, 4, 5) is evenly weighted and kept; in place 1 only pose 0 carried weight
    assert np.array_equal(challenge.poses[:, 0], [3.0, 4.0, 5.0, 0.0, 0.0, 0.0])
    assert np.allclose(challenge.log_weights, -math.log(3))


def test_a_right_place_that_drifts_like_the_mode_wins_by_what_the_descriptions_give_it():
    """Two places the scans cannot tell apart, each a cloud jittered by the same motion noise at every
    step: the mode's particles are reweighted and resampled by the cloud, the place's by the challenge.
    The descriptions favour the place by 1 per semantic update, so after 3 of them the margin is about
    3. One candidate path against the mode's best particle per update lost this by its own drift
    (each path's random walk pays range evidence at every scan, the resampled mode never does):
    that margin came to 1.25-1.95 on this setup over seeds 0-4, below the 2 needed."""
    rng = np.random.default_rng(5)
    sigma_scan, jitter, n = 0.05, 0.03, 300
    config = RecoveryConfig(challenge_updates=3, challenge_log_ratio=2.0)
    place_poses = np.column_stack([rng.normal(0.0, 0.05, n), np.zeros(n), np.zeros(n)])
    challenge = Challenge(place_poses, np.zeros(n, dtype=np.int64), config)
    mode, mode_log_weights = rng.normal(0.0, 0.05, n), np.full(n, -math.log(n))
    for step in range(15):
        challenge.poses[:, 0] += rng.normal(0.0, jitter, n)
        mode = mode + rng.normal(0.0, jitter, n)
        place_range = -0.5 * (challenge.poses[:, 0] / sigma_scan) ** 2
        mode_range = -0.5 * (mode / sigma_scan) ** 2
        challenge.add(place_range, mode_range, mode_log_weights, semantic=False)
        mode_log_weights = mode_log_weights + mode_range
        if step % 5 == 4:
            challenge.add(np.ones(n), np.zeros(n), mode_log_weights, semantic=True)
        weights = np.exp(mode_log_weights - np.logaddexp.reduce(mode_log_weights))
        mode = mode[rng.choice(n, n, p=weights)]
        mode_log_weights = np.full(n, -math.log(n))
        challenge.resample(rng)
    assert challenge.decided
    assert 2.0 <= challenge.margin <= 4.0
    assert challenge.won


def test_a_winner_that_fits_the_latest_scan_worse_than_a_fitting_mode_is_flagged():
    """Place 1 leads on evidence; per beam, its best candidate fits the latest scan at -0.4 (place 0's
    best at -0.05, which does not count: it is not the winner), the mode's best particle at -0.2."""
    challenge = Challenge(np.zeros((4, 3)), np.array([0, 0, 1, 1]), RecoveryConfig(challenge_updates=1))
    challenge.add(np.array([0.0, 0.0, 5.0, 5.0]), np.zeros(1), np.zeros(1), semantic=True)
    assert challenge.won
    assert not challenge.fits_worse(0.1, -0.5)  # no scan seen yet
    challenge.record_fit(np.array([-0.05, -1.0, -0.4, -2.0]), mode_fit=-0.2)
    assert challenge.place_fit == pytest.approx([-0.05, -0.4])
    assert challenge.fits_worse(0.1, -0.5)  # -0.4 < -0.2 - 0.1
    assert not challenge.fits_worse(0.25, -0.5)  # within the margin
    assert not challenge.fits_worse(0.1, -0.1)  # the mode does not fit: nothing to defend
    assert not challenge.fits_worse(None, -0.5)  # off
    challenge.record_fit(np.array([-0.05, -1.0, -0.25, -2.0]), mode_fit=-0.2)
    assert not challenge.fits_worse(0.1, -0.5)


def test_candidate_groups_are_places_of_at_least_five_candidates():
    rng = np.random.default_rng(3)
    here = np.column_stack([rng.normal(2.0, 0.1, 8), rng.normal(1.0, 0.1, 8), np.full(8, 0.3)])
    facing_away = here + [0.0, 0.0, math.pi]
    alone = np.array([[20.0, 20.0, 0.0], [-20.0, 5.0, 1.0]])
    labels = candidate_groups(np.concatenate([here, facing_away, alone]), EstimateConfig())
    assert len(set(labels[:8])) == 1 and len(set(labels[8:16])) == 1
    assert labels[0] != labels[8] and labels[0] >= 0 and labels[8] >= 0
    assert np.all(labels[16:] == -1)


def test_only_semantic_updates_decide_a_challenge():
    challenge = Challenge(np.zeros((1, 3)), np.zeros(1, dtype=np.int64), RecoveryConfig(challenge_updates=1))
    challenge.add(np.array([5.0]), np.array([0.0]), np.zeros(1), semantic=False)
    assert challenge.margin == pytest.approx(5.0) and not challenge.decided
    challenge.add(np.array([0.0]), np.array([0.0]), np.zeros(1), semantic=True)
    assert challenge.won


def test_augmented_mcl_injects_by_one_minus_fast_over_slow():
    monitor = AugmentedMclMonitor(AmclConfig(alpha_slow=0.1, alpha_fast=0.5), enabled=True)
    monitor.observe(1.0)
    assert monitor.injection_probability == 0.0  # both averages start at the first likelihood
    monitor.observe(0.0)  # not a likelihood: ignored
    monitor.observe(math.nan)
    monitor.observe(0.2)
    w_slow, w_fast = 1.0 + 0.1 * (0.2 - 1.0), 1.0 + 0.5 * (0.2 - 1.0)
    assert monitor.injection_probability == pytest.approx(1.0 - w_fast / w_slow)


@pytest.mark.parametrize(("alpha_slow", "alpha_fast", "enabled"), [(0.0, 0.0, True), (0.1, 0.5, False)])
def test_augmented_mcl_without_rates_or_recovery_never_injects(alpha_slow, alpha_fast, enabled):
    monitor = AugmentedMclMonitor(AmclConfig(alpha_slow=alpha_slow, alpha_fast=alpha_fast), enabled=enabled)
    for likelihood in (1.0, 0.01, 0.001):
        monitor.observe(likelihood)
    assert monitor.injection_probability == 0.0
