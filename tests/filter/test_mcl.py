"""The MCL core's side of the Localizer protocol the live core drives: initialize, forget_odometry, reset."""

from __future__ import annotations

import numpy as np
import pytest

from tests.filter import world
from vlmgloc.config import preset
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.baselines import AmclLocalizer
from vlmgloc.filter.particles import ParticleSet
from vlmgloc.filter.range_model import PreparedScan
from vlmgloc.filter.types import Localizer
from vlmgloc.filter.vlm_gloc import make_localizer
from vlmgloc.geometry import ellipse_semi_major
from vlmgloc.maps import OccupancyMap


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


@pytest.mark.parametrize("share", [None, 0.25])
def test_injected_particles_carry_the_mean_weight_or_the_given_share_and_the_rest_keep_their_proportions(
    setting, share
):
    occupancy, _, _ = setting
    localizer = make_localizer("amcl", occupancy, None, preset("grocery"), np.random.default_rng(1))
    n = len(localizer.particles)
    weights = np.random.default_rng(2).random(n)
    localizer.particles.log_weights = np.log(weights / weights.sum())
    fresh = np.tile([1.0, 2.0, 0.5], (n // 4, 1))
    localizer.inject(fresh, share)
    new = np.all(localizer.particles.poses == fresh[0], axis=1)
    after = localizer.particles.weights()
    assert new.sum() == n // 4
    assert np.allclose(after[new], after[new][0])
    if share is None:  # 1/N against the old weights, then normalized
        np.testing.assert_allclose(after[~new] / after[new][0], weights[~new] / weights.sum() * n)
    else:
        assert after[new].sum() == pytest.approx(0.25)
        np.testing.assert_allclose(after[~new], 0.75 * weights[~new] / weights[~new].sum())


def test_beam_skipping_leaves_a_beam_out_of_the_weights_but_not_out_of_the_health_check():
    """A held cloud facing a wall with one beam ending on a person the map lacks: the weights skip that
    beam, the health check (what judges the mode) still scores it."""
    grid = np.zeros((40, 40), dtype=np.int8)
    grid[:, 30] = 100  # a wall at x = 3.0 m
    occupancy = OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))
    config = preset("lab", range_model={"beam_skip": True}, recovery={"enabled": False})
    localizer = AmclLocalizer(occupancy, config, np.random.default_rng(0))
    pose = np.array([1.05, 2.05, 0.0])
    localizer.particles = ParticleSet.uniform_weights(np.tile(pose, (50, 1)))
    localizer.confidence.held = True
    angles = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])
    ranges = 1.95 / np.cos(angles)
    ranges[2] = 1.0  # the person
    scan = PreparedScan.from_arrays(ranges, angles, 8.0)
    estimate = localizer.step(np.zeros(3), scan)
    assert localizer.info.extra["beams_skipped"] == 1.0
    full = localizer.field.evaluate(estimate.pose[None, :], scan).log_likelihoods()[0] / scan.n_beams
    assert localizer.info.extra["range_health"] == pytest.approx(full)
    kept = localizer.field.beam_mask(np.tile(pose, (50, 1)), scan)
    assert kept is not None and localizer.field.evaluate(pose[None, :], scan, beams=kept).n_beams == 4


@pytest.mark.parametrize("see_through_check", [0.4, None])
def test_a_held_mode_whose_beams_pass_into_a_mapped_block_is_not_converged(see_through_check):
    """A wall at x = 0 behind the robot and a 1 m thick block at x = 3..4 m ahead: a lidar's beams that
    end 0.5 m inside the block fit the distance field as well as beams on its face (distance 0 inside an
    obstacle) yet passed through the face; only the see-through check tells them apart. These worlds of one
    wall fit a few beams anywhere along it: the look-alike check (tests/filter/test_lookalike.py) would
    withhold every claim, so here and below it is off to test each rule alone."""
    grid = np.zeros((40, 60), dtype=np.int8)
    grid[:, 0] = 100
    grid[:, 30:40] = 100
    occupancy = OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))
    config = preset(
        "lab", recovery={"enabled": False}, estimate={"max_see_through": see_through_check, "lookalike_check": False}
    )
    pose = np.array([1.05, 2.05, 0.0])
    ahead = np.linspace(-0.3, 0.3, 7)
    angles = np.r_[ahead, np.pi]

    def run(depth: float) -> tuple[bool, dict[str, float], str | None]:
        localizer = AmclLocalizer(occupancy, config, np.random.default_rng(0))
        localizer.particles = ParticleSet.uniform_weights(np.tile(pose, (200, 1)))
        scan = PreparedScan.from_arrays(np.r_[(1.95 + depth) / np.cos(ahead), 1.0], angles, 8.0)
        for _ in range(config.estimate.confirm_updates + 2):
            estimate = localizer.step(np.zeros(3), scan)
        assert localizer.info.extra["range_health"] > config.estimate.min_range_health
        return estimate.converged, localizer.info.extra, localizer.info.withheld

    on_face, extra, withheld = run(0.0)
    assert on_face and extra.get("see_through", 0.0) == 0.0 and withheld is None
    inside, extra, withheld = run(0.5)
    assert inside is (see_through_check is None)
    assert withheld == (None if see_through_check is None else "scan_fit")
    if see_through_check is not None:
        assert extra["see_through"] == pytest.approx(7 / 8)
    else:
        assert "see_through" not in extra


def test_a_scan_that_returned_nothing_confirms_no_pose_but_may_rule_one_out():
    """A held cloud facing a wall 1.95 m ahead: scans on the wall confirm it; scans with no return at all
    (a depth camera facing open floor) withdraw converged without restarting the count; no-return rays
    that pass through the wall count against the pose and restart it."""
    grid = np.zeros((40, 40), dtype=np.int8)
    grid[:, 30] = 100
    occupancy = OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))
    config = preset("lab", recovery={"enabled": False}, estimate={"lookalike_check": False})  # as below
    localizer = AmclLocalizer(occupancy, config, np.random.default_rng(0))
    pose = np.array([1.05, 2.05, 0.0])
    localizer.particles = ParticleSet.uniform_weights(np.tile(pose, (200, 1)))
    angles = np.linspace(-0.3, 0.3, 7)
    on_wall = PreparedScan.from_arrays(1.95 / np.cos(angles), angles, 5.0, 0.2)
    nothing = PreparedScan.from_arrays(np.full(7, np.nan), angles, 5.0, 0.2)
    through = PreparedScan.from_arrays(np.full(7, np.nan), angles, 5.0, 0.2, no_return=np.ones(7, dtype=bool))
    assert nothing.n_judged == 0 and through.n_beams == 0 and through.n_free == 7
    states = [localizer.step(np.zeros(3), on_wall).converged for _ in range(config.estimate.confirm_updates + 2)]
    assert states[-1]
    assert not any(localizer.step(np.zeros(3), nothing).converged for _ in range(3))
    assert localizer.info.withheld == "no_returns"
    assert localizer.step(np.zeros(3), on_wall).converged  # the count went on
    assert localizer.info.withheld is None
    # free rays facing the open end behind: nothing to rule out, nothing entered in the health window
    window = list(localizer._range_health)
    open_end = PreparedScan.from_arrays(np.full(7, np.nan), angles + np.pi, 5.0, 0.2, no_return=np.ones(7, dtype=bool))
    assert not localizer.step(np.zeros(3), open_end).converged
    assert localizer.info.extra["range_health"] == 0.0 and list(localizer._range_health) == window
    for _ in range(3):
        assert not localizer.step(np.zeros(3), through).converged
    assert localizer.info.extra["see_through"] == 1.0 and localizer.info.extra["range_health"] < 0.0
    assert localizer.info.withheld == "scan_fit"
    assert not localizer.step(np.zeros(3), on_wall).converged  # ruled out: the confirmation starts again
    assert localizer.info.withheld == "scan_fit"  # the health window's median is still of through scans


@pytest.mark.parametrize("limit", [0.8, None])
def test_a_cloud_spread_along_a_wall_is_not_converged_while_its_ellipse_is_wider_than_the_limit(limit):
    """A held cloud facing a wall 1.95 m ahead: the wall fixes x, nothing fixes y. Tight, it is converged;
    spread along the wall (y standard deviation 0.5 m; the mode's particles within 1 m give a 95 %
    semi-major axis near 1 m) it is not, with the 0.8 m limit, and the confirmation count goes on, so it is converged again as soon as it is tight."""
    grid = np.zeros((60, 40), dtype=np.int8)
    grid[:, 30] = 100
    occupancy = OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))
    config = preset(
        "lab", recovery={"enabled": False}, estimate={"max_converged_ellipse_m": limit, "lookalike_check": False}
    )
    localizer = AmclLocalizer(occupancy, config, np.random.default_rng(0))
    pose = np.array([1.05, 3.05, 0.0])
    tight = ParticleSet.uniform_weights(np.tile(pose, (400, 1)))
    localizer.particles = tight
    angles = np.linspace(-0.3, 0.3, 7)
    on_wall = PreparedScan.from_arrays(1.95 / np.cos(angles), angles, 5.0, 0.2)
    states = [localizer.step(np.zeros(3), on_wall).converged for _ in range(config.estimate.confirm_updates + 2)]
    assert states[-1]
    spread = np.tile(pose, (400, 1))
    spread[:, 1] += np.random.default_rng(1).normal(0.0, 0.5, 400)
    localizer.particles = ParticleSet.uniform_weights(spread)
    estimate = localizer.step(np.zeros(3), on_wall)
    assert ellipse_semi_major(estimate.covariance) > 0.9
    assert estimate.converged is (limit is None)
    assert localizer.info.withheld == (None if limit is None else "ellipse")
    localizer.particles = ParticleSet.uniform_weights(np.tile(pose, (400, 1)))
    assert localizer.step(np.zeros(3), on_wall).converged


def test_a_held_mode_is_not_converged_before_it_has_travelled_min_alone_travel_m():
    """A tight cloud driving straight at a wall 2 m ahead, 0.05 m a step, its scans true to the pose.
    With ``min_alone_travel_m`` 0.5 the claim waits for 0.5 m of travel as a held mode (about ten steps)
    and then comes; the poses are the same as without it (the rule only withholds the state)."""
    grid = np.zeros((60, 40), dtype=np.int8)
    grid[:, 30] = 100
    occupancy = OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))
    angles = np.linspace(-0.3, 0.3, 7)

    def drive(limit):
        config = preset(
            "lab", recovery={"enabled": False}, estimate={"min_alone_travel_m": limit, "lookalike_check": False}
        )
        localizer = AmclLocalizer(occupancy, config, np.random.default_rng(0))
        localizer.particles = ParticleSet.uniform_weights(np.tile([1.0, 3.05, 0.0], (400, 1)))
        states, travelled, poses = [], [], []
        reasons.clear()
        for k in range(30):
            x = 1.0 + 0.05 * k
            scan = PreparedScan.from_arrays((3.0 - x) / np.cos(angles), angles, 5.0, 0.2)
            estimate = localizer.step(np.array([x, 0.0, 0.0]), scan)
            states.append(estimate.converged)
            travelled.append(localizer.confidence.alone_travel_m)
            poses.append(estimate.pose)
            reasons.append(localizer.info.withheld)
        return states, travelled, np.array(poses), config

    reasons: list[str | None] = []
    free, _, free_poses, config = drive(0.0)
    waited, travelled, poses, _ = drive(0.5)
    assert free.index(True) == config.estimate.confirm_updates - 1 and all(free[free.index(True) :])
    first = waited.index(True)
    assert all(waited[first:]) and travelled[first] >= 0.5 > travelled[first - 1]
    assert not any(waited[:first]) and first > free.index(True)
    confirmed = free.index(True)
    assert set(reasons[:confirmed]) == {"confirming"} and set(reasons[confirmed:first]) == {"travel"}
    assert set(reasons[first:]) == {None}
    np.testing.assert_array_equal(poses, free_poses)


def test_each_check_that_withholds_converged_names_itself_in_step_info():
    """``StepInfo.withheld`` on hand-made clouds in an empty room, no scan (the checks that need one are
    named in the tests above): 16 places of 1/16 of the weight each hold no mode of
    ``min_mode_weight``; a 3 m square is one mode wider than ``converged_spread_m``; two tight places of
    equal weight compete; one tight place has not been confirmed yet; the same place 2.5 m on jumped."""
    grid = np.zeros((100, 120), dtype=np.int8)
    grid[[0, -1], :] = grid[:, [0, -1]] = 100
    occupancy = OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))
    config = preset("lab", recovery={"enabled": False}, estimate={"lookalike_check": False})
    assert config.estimate.min_mode_weight > 1 / 16

    def withheld(*clouds: np.ndarray) -> str | None:
        localizer = AmclLocalizer(occupancy, config, np.random.default_rng(0))
        for poses in clouds:
            localizer.particles = ParticleSet.uniform_weights(np.asarray(poses, dtype=np.float64))
            localizer.step(np.zeros(3))
        return localizer.info.withheld

    def place(x: float, y: float, n: int = 200) -> np.ndarray:
        return np.tile([x, y, 0.0], (n, 1))

    rng = np.random.default_rng(1)
    square = np.column_stack([rng.uniform(3.5, 6.5, 800), rng.uniform(3.5, 6.5, 800), np.zeros(800)])
    sixteen = np.vstack([place(1.5 + 2.5 * i, 1.5 + 2.0 * j, 25) for i in range(4) for j in range(4)])
    assert withheld(sixteen) == "no_mode"
    assert withheld(square) == "spread"
    assert withheld(np.vstack([place(2.0, 2.0), place(7.0, 2.0)])) == "competing"
    assert withheld(place(2.0, 2.0)) == "confirming"
    assert withheld(place(2.0, 2.0), place(4.5, 2.0)) == "jumped"
