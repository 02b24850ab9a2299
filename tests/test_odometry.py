"""The one odometry motion model: increments (vector and scalar agree), noise statistics, folding of
reversals, chaining, synthesized odometry (seeded, drifting with the stated variance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from vlmgloc.config import MotionConfig
from vlmgloc.errors import TrajectoryError
from vlmgloc.geometry import angle_diff, se2_compose, se2_relative
from vlmgloc.odometry import (
    OdometryNoise,
    folded_rotation,
    increment_std,
    integrate_increments,
    odometry_increment,
    odometry_increments,
    sample_increments,
    synthesize_odometry,
)
from vlmgloc.sim.config import OdometryDrift


def test_increments_round_trip() -> None:
    rng = np.random.default_rng(0)
    gt = np.cumsum(rng.normal(0, 0.1, (50, 3)), axis=0)
    inc = odometry_increments(gt)
    steps = np.column_stack([inc[:, 1] * np.cos(inc[:, 0]), inc[:, 1] * np.sin(inc[:, 0]), inc[:, 0] + inc[:, 2]])
    np.testing.assert_allclose(se2_compose(gt[:-1], steps)[:, :2], gt[1:, :2], atol=1e-9)
    np.testing.assert_allclose(
        integrate_increments(inc, gt[0]), np.column_stack([gt[:, :2], angle_diff(gt[:, 2], 0.0)]), atol=1e-9
    )


def test_scalar_and_vector_increments_agree() -> None:
    rng = np.random.default_rng(5)
    poses = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-3, 3, 200), rng.uniform(-np.pi, np.pi, 200)])
    poses[10] = poses[9]  # still
    poses[20, :2] = poses[19, :2]  # pure rotation
    vector = odometry_increments(poses)
    scalar = np.array([odometry_increment(poses[i], poses[i + 1]) for i in range(len(poses) - 1)])
    np.testing.assert_allclose(angle_diff(vector[:, [0, 2]], scalar[:, [0, 2]]), 0.0, atol=1e-9)
    np.testing.assert_allclose(vector[:, 1], scalar[:, 1], atol=1e-12)
    assert vector[19, 0] == 0.0 and scalar[19, 0] == 0.0


def test_increment_of_forward_motion_turn_and_reverse() -> None:
    assert odometry_increment(np.array([1.0, 2.0, 0.0]), np.array([2.0, 2.0, 0.0])) == pytest.approx((0.0, 1.0, 0.0))
    rot1, trans, rot2 = odometry_increment(np.array([0.0, 0.0, np.pi / 2]), np.array([1.0, 1.0, np.pi]))
    assert (rot1, trans, rot2) == pytest.approx((-np.pi / 4, np.sqrt(2), 3 * np.pi / 4))
    # Pure rotation: no spurious first rotation from atan2 of a zero translation.
    assert odometry_increment(np.zeros(3), np.array([0.0, 0.0, 0.5])) == pytest.approx((0.0, 0.0, 0.5))
    rot1, trans, _ = odometry_increment(np.zeros(3), np.array([-1.0, 0.0, 0.0]))
    assert abs(rot1) == pytest.approx(np.pi) and trans == pytest.approx(1.0)


def test_reversing_is_a_small_rotation_for_the_noise() -> None:
    steps = odometry_increments([[0.0, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    assert abs(steps[0, 0]) == pytest.approx(np.pi) and steps[0, 1] == pytest.approx(0.5)
    assert folded_rotation(steps[:, 0]) == pytest.approx([0.0], abs=1e-12)
    assert folded_rotation(-3.0) == pytest.approx(np.pi - 3.0)
    assert folded_rotation(0.4) == 0.4
    noise = OdometryNoise(alphas=(0.1, 0.0, 0.0, 1.0))
    _, sd_trans, _ = increment_std(steps[:, 0], steps[:, 1], steps[:, 2], noise)
    assert sd_trans == pytest.approx([0.0], abs=1e-9)  # a4 (rot1^2 + rot2^2) with both folded to 0


def test_scalar_and_array_standard_deviations_agree_and_are_floored() -> None:
    noise = OdometryNoise(alphas=(0.05, 0.02, 0.02, 0.01), min_translation_std_m=0.005, min_rotation_std_rad=0.002)
    rot1, trans, rot2 = np.array([0.3, 0.0, 2.9]), np.array([0.5, 0.0, 0.1]), np.array([-0.2, 0.0, -2.8])
    array = np.column_stack(increment_std(rot1, trans, rot2, noise))
    scalar = np.array([increment_std(float(a), float(b), float(c), noise) for a, b, c in zip(rot1, trans, rot2)])
    np.testing.assert_allclose(array, scalar, rtol=1e-15)
    np.testing.assert_allclose(array[1], [0.002, 0.005, 0.002])
    assert array[0, 0] == pytest.approx(math.sqrt(0.05 * 0.09 + 0.02 * 0.25))


@pytest.mark.parametrize("alphas", [(0.05, 0.01, 0.02, 0.005), (0.2, 0.05, 0.1, 0.02)])
def test_sampled_noise_matches_the_motion_model(alphas: tuple[float, float, float, float]) -> None:
    rng = np.random.default_rng(2)
    noise = OdometryNoise(alphas=alphas)
    n = 20000
    straight = np.tile([0.0, 0.5, 0.0], (n, 1))
    turn = np.tile([0.4, 0.0, 0.3], (n, 1))
    a1, a2, a3, a4 = alphas
    s = sample_increments(straight, noise, rng)
    assert np.std(s[:, 1]) == pytest.approx(math.sqrt(a3) * 0.5, rel=0.05)
    assert np.std(s[:, 0]) == pytest.approx(math.sqrt(a2) * 0.5, rel=0.05)
    t = sample_increments(turn, noise, rng)
    assert np.std(t[:, 0]) == pytest.approx(math.sqrt(a1) * 0.4, rel=0.05)
    assert np.std(t[:, 2]) == pytest.approx(math.sqrt(a1) * 0.3, rel=0.05)
    assert np.std(t[:, 1]) == pytest.approx(math.sqrt(a4 * (0.4**2 + 0.3**2)), rel=0.05)
    assert abs(np.mean(s[:, 1]) - 0.5) < 4 * math.sqrt(a3) * 0.5 / math.sqrt(n)


def test_scale_and_heading_bias_are_systematic() -> None:
    steps = np.tile([0.0, 1.0, 0.0], (10, 1))
    zero = OdometryNoise(alphas=(0, 0, 0, 0))
    biased = sample_increments(steps, zero, np.random.default_rng(0), scale=1.1, yaw_bias_per_m=0.01)
    np.testing.assert_allclose(biased, np.tile([0.0, 1.1, 0.01], (10, 1)))


def test_noise_free_odometry_is_the_trajectory_moved_rigidly() -> None:
    rng = np.random.default_rng(1)
    poses = np.column_stack(
        [np.cumsum(rng.uniform(0, 0.3, 50)), np.cumsum(rng.uniform(-0.1, 0.1, 50)), rng.uniform(-np.pi, np.pi, 50)]
    )
    zero = OdometryNoise(alphas=(0.0, 0.0, 0.0, 0.0))
    odom = synthesize_odometry(poses, zero, rng, start=(5.0, -1.0, 1.0))
    np.testing.assert_allclose(odom[0], [5.0, -1.0, 1.0])
    np.testing.assert_allclose(se2_relative(odom[:-1], odom[1:]), se2_relative(poses[:-1], poses[1:]), atol=1e-9)


def test_odometry_is_seeded_and_drifts_with_the_stated_variance() -> None:
    straight = np.column_stack([np.arange(2001, dtype=float), np.zeros(2001), np.zeros(2001)])
    noise = OdometryNoise(alphas=(0.0, 0.0, 0.01, 0.0))
    a = synthesize_odometry(straight, noise, np.random.default_rng(3))
    b = synthesize_odometry(straight, noise, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    steps = np.diff(a[:, 0])
    assert np.std(steps) == pytest.approx(0.1, rel=0.1)  # sqrt(alpha3 * 1 m^2)
    assert np.allclose(a[:, 1], 0.0) and np.allclose(a[:, 2], 0.0)
    turning = OdometryNoise(alphas=(0.0, 0.0025, 0.0, 0.0))
    c = synthesize_odometry(straight, turning, np.random.default_rng(4))
    heading_steps = angle_diff(c[1:, 2], c[:-1, 2])
    assert np.std(heading_steps) == pytest.approx(math.sqrt(2 * 0.0025), rel=0.1)  # rot1 and rot2
    assert np.abs(c[-1, 1]) > 1.0  # heading noise bends the path: it drifts


def test_bad_noise_and_bad_poses_are_clear_errors() -> None:
    with pytest.raises(ValidationError, match="greater than or equal to 0"):
        OdometryNoise(alphas=(-1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValidationError):
        OdometryNoise(alphas=(float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(TrajectoryError):
        synthesize_odometry([[0.0, np.nan, 0.0]], OdometryNoise(), np.random.default_rng(0))
    assert synthesize_odometry(np.zeros((0, 3)), OdometryNoise(), np.random.default_rng(0)).shape == (0, 3)


def test_filter_and_simulator_settings_are_the_one_noise_type() -> None:
    assert isinstance(MotionConfig(), OdometryNoise)
    assert isinstance(OdometryDrift(), OdometryNoise)
    with pytest.raises(ValidationError):
        MotionConfig(alphas=(0.1, -0.1, 0.0, 0.0))
