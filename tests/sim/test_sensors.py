"""Odometry and scan noise statistics stay within their parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.geometry import se2_compose, se2_inverse, se2_relative
from vlmgloc.maps import OccupancyMap
from vlmgloc.sim.config import OdometryNoise, ScanConfig
from vlmgloc.sim.sensors import (
    odometry_increments, ray_disc_ranges, sample_odometry_increments, scan_angles, simulate_odometry, simulate_scans,
)


def test_increments_round_trip() -> None:
    rng = np.random.default_rng(0)
    gt = np.cumsum(rng.normal(0, 0.1, (50, 3)), axis=0)
    inc = odometry_increments(gt)
    steps = np.column_stack([inc[:, 1] * np.cos(inc[:, 0]), inc[:, 1] * np.sin(inc[:, 0]), inc[:, 0] + inc[:, 2]])
    np.testing.assert_allclose(se2_compose(gt[:-1], steps)[:, :2], gt[1:, :2], atol=1e-9)


def test_noise_free_odometry_is_gt_in_the_odometry_frame() -> None:
    rng = np.random.default_rng(1)
    gt = np.column_stack([np.linspace(2, 8, 40), 3 + np.sin(np.linspace(0, 3, 40)), np.linspace(0.2, 1.5, 40)])
    odom = simulate_odometry(gt, OdometryNoise(alphas=(0, 0, 0, 0), scale_bias_std=0, yaw_bias_std_rad_per_m=0), rng)
    expected = se2_compose(se2_inverse(gt[0]), gt)
    np.testing.assert_allclose(odom, expected, atol=1e-9)


@pytest.mark.parametrize("alphas", [(0.05, 0.01, 0.02, 0.005), (0.2, 0.05, 0.1, 0.02)])
def test_odometry_noise_matches_the_motion_model(alphas: tuple[float, float, float, float]) -> None:
    rng = np.random.default_rng(2)
    noise = OdometryNoise(alphas=alphas)
    n = 20000
    straight = np.tile([0.0, 0.5, 0.0], (n, 1))
    turn = np.tile([0.4, 0.0, 0.3], (n, 1))
    a1, a2, a3, a4 = alphas
    s = sample_odometry_increments(straight, noise, rng)
    assert np.std(s[:, 1]) == pytest.approx(math.sqrt(a3) * 0.5, rel=0.05)
    assert np.std(s[:, 0]) == pytest.approx(math.sqrt(a2) * 0.5, rel=0.05)
    t = sample_odometry_increments(turn, noise, rng)
    assert np.std(t[:, 0]) == pytest.approx(math.sqrt(a1) * 0.4, rel=0.05)
    assert np.std(t[:, 2]) == pytest.approx(math.sqrt(a1) * 0.3, rel=0.05)
    assert np.std(t[:, 1]) == pytest.approx(math.sqrt(a4 * (0.4**2 + 0.3**2)), rel=0.05)
    assert abs(np.mean(s[:, 1]) - 0.5) < 4 * math.sqrt(a3) * 0.5 / math.sqrt(n)


def test_odometry_drifts_like_its_bias() -> None:
    rng = np.random.default_rng(3)
    gt = np.column_stack([np.linspace(0, 50, 501), np.zeros(501), np.zeros(501)])
    noise = OdometryNoise(alphas=(0, 0, 0, 0), scale_bias_std=0.02, yaw_bias_std_rad_per_m=0.0)
    lengths = [np.hypot(*simulate_odometry(gt, noise, rng)[-1, :2]) for _ in range(400)]
    assert np.std(lengths) / 50.0 == pytest.approx(0.02, rel=0.15)
    noisy = OdometryNoise()
    end = [se2_relative(np.zeros(3), simulate_odometry(gt, noisy, rng)[-1]) for _ in range(100)]
    assert np.mean([np.hypot(e[0] - 50, e[1]) for e in end]) > 0.05   # it really drifts


def wall_map(distance: float) -> OccupancyMap:
    grid = np.zeros((200, 400), dtype=np.int8)
    grid[:, int(round(distance / 0.05)):] = 100
    return OccupancyMap.from_array(grid, 0.05, origin=(0.0, -5.0, 0.0))


def test_scan_noise_dropout_and_max_range() -> None:
    rng = np.random.default_rng(4)
    cfg = ScanConfig(fov_deg=10.0, beams=11, range_min_m=0.2, range_max_m=8.0, sigma_m=0.03, dropout=0.05)
    poses = np.zeros((4000, 3))
    ranges = simulate_scans(wall_map(3.0), poses, cfg, rng)
    centre = ranges[:, 5]
    valid = centre[~np.isnan(centre)]
    assert np.mean(np.isnan(centre)) == pytest.approx(0.05, abs=0.012)
    assert np.std(valid) == pytest.approx(0.03, rel=0.08)
    assert np.mean(valid) == pytest.approx(3.0, abs=0.01)
    far = simulate_scans(wall_map(9.0), poses[:50], cfg, rng)
    assert np.isnan(far).all()                       # past range_max: no return, never a fake max reading


def test_depth_camera_noise_grows_with_range() -> None:
    rng = np.random.default_rng(5)
    cfg = ScanConfig(fov_deg=10.0, beams=3, range_min_m=0.2, range_max_m=5.0, sigma_m=0.02, sigma_per_m2=0.01, dropout=0.0)
    near = simulate_scans(wall_map(1.0), np.zeros((3000, 3)), cfg, rng)[:, 1]
    far = simulate_scans(wall_map(4.0), np.zeros((3000, 3)), cfg, rng)[:, 1]
    assert np.std(near) == pytest.approx(0.03, rel=0.1)
    assert np.std(far) == pytest.approx(0.18, rel=0.1)


def test_full_circle_scan_has_no_duplicate_beam() -> None:
    angle_min, inc, angles = scan_angles(ScanConfig(fov_deg=360, beams=180, range_min_m=0.3, range_max_m=30,
                                                    sigma_m=0.03, dropout=0.0))
    assert angle_min == pytest.approx(-math.pi)
    assert angles[-1] + inc == pytest.approx(math.pi)


def test_ray_disc_known_answer() -> None:
    origins = np.array([[0.0, 0.0]])
    angles = np.array([[0.0, math.pi / 2, math.pi]])
    discs = np.array([[[3.0, 0.0], [np.nan, np.nan]]])
    r = ray_disc_ranges(origins, angles, discs, 0.5)
    assert r[0, 0] == pytest.approx(2.5)
    assert np.isinf(r[0, 1]) and np.isinf(r[0, 2])
