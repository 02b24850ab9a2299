"""Odometry and scan noise statistics stay within their parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.geometry import se2_compose, se2_inverse, se2_relative
from vlmgloc.maps import OccupancyMap
from vlmgloc.sim.config import OdometryDrift, ScanConfig
from vlmgloc.sim.sensors import ray_disc_ranges, scan_angles, simulate_odometry, simulate_scans


def test_noise_free_odometry_is_gt_in_the_odometry_frame() -> None:
    rng = np.random.default_rng(1)
    gt = np.column_stack([np.linspace(2, 8, 40), 3 + np.sin(np.linspace(0, 3, 40)), np.linspace(0.2, 1.5, 40)])
    odom = simulate_odometry(gt, OdometryDrift(alphas=(0, 0, 0, 0), scale_bias_std=0, yaw_bias_std_rad_per_m=0), rng)
    expected = se2_compose(se2_inverse(gt[0]), gt)
    np.testing.assert_allclose(odom, expected, atol=1e-9)


def test_odometry_drifts_like_its_bias() -> None:
    rng = np.random.default_rng(3)
    gt = np.column_stack([np.linspace(0, 50, 501), np.zeros(501), np.zeros(501)])
    noise = OdometryDrift(alphas=(0, 0, 0, 0), scale_bias_std=0.02, yaw_bias_std_rad_per_m=0.0)
    lengths = [np.hypot(*simulate_odometry(gt, noise, rng)[-1, :2]) for _ in range(400)]
    assert np.std(lengths) / 50.0 == pytest.approx(0.02, rel=0.15)
    noisy = OdometryDrift()
    end = [se2_relative(np.zeros(3), simulate_odometry(gt, noisy, rng)[-1]) for _ in range(100)]
    assert np.mean([np.hypot(e[0] - 50, e[1]) for e in end]) > 0.05  # it really drifts


def wall_map(distance: float) -> OccupancyMap:
    grid = np.zeros((200, 400), dtype=np.int8)
    grid[:, int(round(distance / 0.05)) :] = 100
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
    assert np.isnan(far).all()  # past range_max: no return, never a fake max reading


def test_depth_camera_noise_grows_with_range() -> None:
    rng = np.random.default_rng(5)
    cfg = ScanConfig(
        fov_deg=10.0, beams=3, range_min_m=0.2, range_max_m=5.0, sigma_m=0.02, sigma_per_m2=0.01, dropout=0.0
    )
    near = simulate_scans(wall_map(1.0), np.zeros((3000, 3)), cfg, rng)[:, 1]
    far = simulate_scans(wall_map(4.0), np.zeros((3000, 3)), cfg, rng)[:, 1]
    assert np.std(near) == pytest.approx(0.03, rel=0.1)
    assert np.std(far) == pytest.approx(0.18, rel=0.1)


def test_full_circle_scan_has_no_duplicate_beam() -> None:
    angle_min, inc, angles = scan_angles(
        ScanConfig(fov_deg=360, beams=180, range_min_m=0.3, range_max_m=30, sigma_m=0.03, dropout=0.0)
    )
    assert angle_min == pytest.approx(-math.pi)
    assert angles[-1] + inc == pytest.approx(math.pi)


def test_ray_disc_known_answer() -> None:
    origins = np.array([[0.0, 0.0]])
    angles = np.array([[0.0, math.pi / 2, math.pi]])
    discs = np.array([[[3.0, 0.0], [np.nan, np.nan]]])
    r = ray_disc_ranges(origins, angles, discs, 0.5)
    assert r[0, 0] == pytest.approx(2.5)
    assert np.isinf(r[0, 1]) and np.isinf(r[0, 2])
