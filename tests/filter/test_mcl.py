"""The MCL core's side of the Localizer protocol the live core drives: initialize, forget_odometry, reset."""

from __future__ import annotations

import numpy as np
import pytest

from tests.filter import world
from vlmgloc.config import preset
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.types import Localizer
from vlmgloc.filter.vlm_gloc import make_localizer


@pytest.fixture(scope="module")
def setting():
    occupancy, _, smap, drive = world.drive_setting(2)
    return occupancy, smap, drive


@pytest.mark.parametrize("method", ["vlmgloc", "amcl", "fcs"])
def test_every_localizer_is_a_protocol_localizer(setting, method):
    occupancy, smap, _ = setting
    localizer = make_localizer(method, occupancy, smap, preset("grocery"), np.random.default_rng(0))
    assert isinstance(localizer, Localizer)


def test_initialize_draws_the_given_gaussian_and_skips_seeding(setting):
    occupancy, smap, drive = setting
    config = preset("grocery")
    localizer = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(0))
    cov = np.diag([0.04, 0.09, 0.01])
    localizer.initialize(drive.gt[0], cov, odom=drive.odom[0])
    poses = localizer.particles.poses
    assert len(poses) == config.particles.max_particles and localizer.last_estimate is None
    np.testing.assert_allclose(poses.mean(axis=0), drive.gt[0], atol=0.03)
    np.testing.assert_allclose(np.cov(poses.T), cov, atol=0.01)
    np.testing.assert_array_equal(localizer.previous_odom, drive.odom[0])
    assert localizer.initialized  # no inverse-semantic seeding over a given pose
    localizer.step(drive.odom[1], drive.scans[1], next(o for o in drive.observations if o is not None))
    assert not localizer.info.seeded
    with pytest.raises(LocalizationError, match="positive semi-definite"):
        localizer.initialize(drive.gt[0], np.diag([-1.0, 0.1, 0.1]))


def test_same_generator_same_initial_cloud(setting):
    occupancy, smap, drive = setting
    clouds = []
    for _ in range(2):
        localizer = make_localizer("amcl", occupancy, None, preset("grocery"), np.random.default_rng(5))
        localizer.initialize(drive.gt[0], np.diag([0.1, 0.1, 0.05]))
        clouds.append(localizer.particles.poses.copy())
    np.testing.assert_array_equal(*clouds)


def test_forget_odometry_moves_nothing_across_a_jump(setting):
    occupancy, _, drive = setting
    localizer = make_localizer("amcl", occupancy, None, preset("grocery"), np.random.default_rng(0))
    localizer.initialize(drive.gt[0], np.diag([0.01, 0.01, 0.005]), odom=np.zeros(3))
    localizer.forget_odometry()
    before = localizer.particles.poses.copy()
    localizer.step(np.array([50.0, -20.0, 1.0]))  # a restarted odometry frame far away: no scan, no motion
    np.testing.assert_array_equal(localizer.particles.poses, before)
