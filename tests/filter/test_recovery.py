"""Recovery's three parts on their own: the monitor's medians, the challenge's margin, Augmented MCL's rates."""

import math

import numpy as np
import pytest

from vlmgloc.config import AmclConfig, RecoveryConfig
from vlmgloc.filter.recovery import AugmentedMclMonitor, Challenge, SemanticRecoveryMonitor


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


def test_a_disabled_monitor_never_asks():
    monitor = SemanticRecoveryMonitor(RecoveryConfig(enabled=False, window=1))
    monitor.observe(1.0, -10.0)
    assert monitor.semantic_low and not monitor.should_recover(100)


def test_the_challenge_margin_is_best_candidate_path_against_the_best_mode_particle_per_update():
    """Worked by hand: candidate paths score (0.5 + 1.0) and (2.0 - 1.0); the mode's best particle
    per update scores 0 then 0.5, so the margin is max(1.5, 1.0) - 0.5 = 1.0."""
    challenge = Challenge(np.zeros((2, 3)), RecoveryConfig(challenge_updates=2, challenge_log_ratio=0.9))
    challenge.add(np.array([0.5, 2.0]), np.array([0.0, -2.0, -2.0, -2.0]), semantic=True)
    assert not challenge.decided
    challenge.add(np.array([1.0, -1.0]), np.array([0.5, -3.0]), semantic=True)
    assert challenge.margin == pytest.approx(1.0)
    assert challenge.decided and challenge.won


def test_a_spread_mode_is_not_beaten_by_one_lucky_path_through_its_average():
    """The mode holds particles at the candidate's level and many below: its weight-averaged likelihood is
    lower than the candidate's, its best particle is not. A candidate that is no better than the mode's
    best must not win, however many worse particles the mode carries."""
    config = RecoveryConfig(challenge_updates=1, challenge_log_ratio=0.5)
    challenge = Challenge(np.zeros((1, 3)), config)
    for _ in range(10):
        challenge.add(np.array([-1.0]), np.concatenate([[-1.0], np.full(99, -3.0)]), semantic=True)
    assert challenge.margin == pytest.approx(0.0)
    assert not challenge.won


def test_only_semantic_updates_decide_a_challenge():
    challenge = Challenge(np.zeros((1, 3)), RecoveryConfig(challenge_updates=1, challenge_log_ratio=0.0))
    challenge.add(np.array([5.0]), np.array([0.0]), semantic=False)
    assert challenge.margin == pytest.approx(5.0) and not challenge.decided
    challenge.add(np.array([0.0]), np.array([0.0]), semantic=True)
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
