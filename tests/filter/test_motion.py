import numpy as np
import pytest

from vlmgloc.config import MotionConfig
from vlmgloc.filter.motion import sample_motion_model_odometry


def test_noise_free_motion_is_exact_composition():
    cfg = MotionConfig(alphas=(0, 0, 0, 0), min_translation_std_m=0, min_rotation_std_rad=0)
    poses = np.array([[0.0, 0.0, 0.0], [5.0, -1.0, np.pi / 2]])
    out = sample_motion_model_odometry(
        poses, np.array([10.0, 10.0, 0.0]), np.array([11.0, 10.0, 0.3]), cfg, np.random.default_rng(0)
    )
    assert out[0] == pytest.approx([1.0, 0.0, 0.3])
    assert out[1] == pytest.approx([5.0, 0.0, np.pi / 2 + 0.3])


def test_sample_statistics_match_the_model():
    cfg = MotionConfig(alphas=(0.05, 0.02, 0.02, 0.01), min_translation_std_m=0, min_rotation_std_rad=0)
    n = 200_000
    out = sample_motion_model_odometry(
        np.zeros((n, 3)), np.zeros(3), np.array([1.0, 0.0, 0.0]), cfg, np.random.default_rng(3)
    )
    distance = np.hypot(out[:, 0], out[:, 1])
    # trans ~ N(1, a3 * 1^2); rot1, rot2 ~ N(0, a2 * 1^2) each, so the final heading has variance 2 a2.
    assert distance.mean() == pytest.approx(1.0, abs=2e-3)
    assert distance.var() == pytest.approx(0.02, rel=0.03)
    assert out[:, 2].mean() == pytest.approx(0.0, abs=2e-3)
    assert out[:, 2].var() == pytest.approx(0.04, rel=0.03)
    bearing = np.arctan2(out[:, 1], out[:, 0])
    assert bearing.var() == pytest.approx(0.02, rel=0.03)


def test_rotation_noise_scales_with_rotation():
    cfg = MotionConfig(alphas=(0.05, 0.02, 0.02, 0.01), min_translation_std_m=0, min_rotation_std_rad=0)
    n = 100_000
    out = sample_motion_model_odometry(
        np.zeros((n, 3)), np.zeros(3), np.array([0.0, 0.0, 1.0]), cfg, np.random.default_rng(4)
    )
    assert out[:, 2].mean() == pytest.approx(1.0, abs=3e-3)
    assert out[:, 2].var() == pytest.approx(0.05, rel=0.03)  # rot2 = 1 rad, variance a1 * 1^2
    assert np.hypot(out[:, 0], out[:, 1]).var() == pytest.approx(0.01 * (1 - 2 / np.pi), rel=0.05)  # var of |N(0, a4)|


def test_stationary_robot_and_determinism():
    cfg = MotionConfig()
    poses = np.random.default_rng(0).normal(size=(50, 3))
    assert np.array_equal(
        sample_motion_model_odometry(poses, np.ones(3), np.ones(3), cfg, np.random.default_rng(1)), poses
    )
    a = sample_motion_model_odometry(poses, np.zeros(3), np.array([0.2, 0.1, 0.1]), cfg, np.random.default_rng(7))
    b = sample_motion_model_odometry(poses, np.zeros(3), np.array([0.2, 0.1, 0.1]), cfg, np.random.default_rng(7))
    assert np.array_equal(a, b)
    assert np.all(np.abs(a[:, 2]) <= np.pi)
