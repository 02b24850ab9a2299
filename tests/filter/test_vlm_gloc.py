import numpy as np
import pytest

from tests.filter import world
from vlmgloc.config import preset
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.mcl import capped_range_increment
from vlmgloc.filter.types import Localizer
from vlmgloc.filter.vlm_gloc import make_localizer


@pytest.fixture(scope="module")
def setting():
    return world.drive_setting(1)


def converged_frames(estimates, gt, t_thresh=0.7, r_thresh=np.pi / 4):
    return np.array(
        [world.error(e, g)[0] < t_thresh and world.error(e, g)[1] < r_thresh for e, g in zip(estimates, gt)]
    )


@pytest.mark.parametrize("preset_name", ["grocery", "lab"])
def test_vlmgloc_localizes_globally_from_semantics(setting, preset_name):
    occupancy, _, smap, drive = setting
    loc = make_localizer("vlmgloc", occupancy, smap, preset(preset_name), np.random.default_rng(0))
    assert isinstance(loc, Localizer)
    assert loc.step(drive.odom[0]).pose is None  # a uniform cloud is no answer
    loc.reset(np.random.default_rng(0))
    ests = world.run(loc, drive)
    ok = converged_frames(ests, drive.gt)
    assert ok[:40].any()
    if preset_name == "grocery":
        assert ok[-60:].all()
    else:
        # No online range weighting: position is only pinned where the scene string changes (this world
        # has ~35 distinct strings over 0.5 m cells), so tracking is looser but must stay within 1 m.
        assert converged_frames(ests[-60:], drive.gt[-60:], t_thresh=1.0).all()


def test_amcl_localizes_globally_from_a_uniform_start(setting):
    """AMCL as every entry point runs it: behind the live core's motion gate (nav2's 0.25 m / 0.2 rad).

    Global localization from 1500 uniform particles in this small world fails on some seeds: 6 of 8
    hold the pose over the last 80 frames (6 of 8 also with the former AMCL-internal range gate)."""
    from vlmgloc.live import LiveLocalizer, LiveParams

    occupancy, _, _, drive = setting
    held = 0
    for seed in range(8):
        live = LiveLocalizer(occupancy, None, preset("grocery"), params=LiveParams(method="amcl"), seed=seed)
        ests = []
        for i in range(len(drive.gt)):
            live.on_odometry(0.2 * i, drive.odom[i])
            ests.append(live.on_scan(0.2 * i, drive.scans[i]))
        ok = converged_frames(ests, drive.gt)
        assert not ok[:5].any()
        assert sum(p.updated for p in ests) < 0.6 * len(ests)  # gated: not every 0.15 m frame steps
        if ok[-80:].all():
            held += 1
            assert len(live.filter.particles) < 1500  # KLD shrank the converged cloud
    assert held >= 6


def test_fcs_localizes_with_class_vectors(setting):
    occupancy, _, smap, drive = setting
    loc = make_localizer("fcs", occupancy, smap, preset("grocery"), np.random.default_rng(0))
    ok = converged_frames(world.run(loc, drive), drive.gt)
    assert ok[-60:].all()


def test_hierarchy_uses_no_range_until_the_cloud_converges(setting):
    occupancy, _, smap, drive = setting
    loc = make_localizer("vlmgloc", occupancy, smap, preset("grocery"), np.random.default_rng(0))
    betas, spreads = [], []
    for i in range(60):  # the first semantic observation comes at frame 5: range alone must do nothing before
        loc.step(drive.odom[i], drive.scans[i], drive.observations[i] if i >= 5 else None)
        betas.append(loc.info.range_beta)
        spreads.append(loc.info.spread_m)
    betas, spreads = np.array(betas), np.array(spreads)
    assert np.all(betas[:5] == 0.0) and np.all(spreads[:5] > 3.0)
    assert np.all(betas[spreads >= 3.0] == 0.0) and np.all(betas[spreads < 3.0] == 0.10) and (spreads < 3.0).any()


def test_same_seed_same_estimates(setting):
    occupancy, _, smap, drive = setting
    runs = []
    for _ in range(2):
        loc = make_localizer("vlmgloc", occupancy, smap, preset("grocery"), np.random.default_rng(5))
        runs.append([e.pose for e in world.run(loc, drive, stop=40)])
    assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(*runs))


@pytest.mark.parametrize("preset_name", ["grocery", "lab"])
def test_kidnapped_robot_relocalizes_only_with_recovery(setting, preset_name):
    occupancy, encoder, smap, _ = setting
    base = world.waypoint_poses()
    # Carried from frame 120 of the loop to frame 200 while odometry reports no motion. The lab preset
    # has no online range weighting, so its semantic-only tracking gets a longer drive to settle.
    gt = np.concatenate([base[:120], base[200:]] + ([base[:40]] if preset_name == "lab" else []))
    drive = world.simulate_drive(occupancy, encoder, np.random.default_rng(1), gt=gt, kidnap_at=120)
    results, recoveries = {}, {}
    for enabled in (False, True):
        loc = make_localizer(
            "vlmgloc", occupancy, smap, preset(preset_name, recovery={"enabled": enabled}), np.random.default_rng(0)
        )
        ests, recovered = [], []
        for i in range(len(gt)):
            ests.append(loc.step(drive.odom[i], drive.scans[i], drive.observations[i]))
            recovered.append(loc.info.recovered)
        results[enabled], recoveries[enabled] = converged_frames(ests, drive.gt), np.flatnonzero(recovered)
    for ok in results.values():
        assert ok[90:120].all()  # localized before the kidnapping
    assert not results[False][-30:].any() and len(recoveries[False]) == 0
    assert any(120 < r <= 150 for r in recoveries[True])
    assert results[True][-30:].all()


def test_capped_range_increment():
    ll = np.array([-10.0, -20.0, -30.0, -110.0])
    assert capped_range_increment(ll, 0.1, None) == pytest.approx([0.0, -1.0, -2.0, -10.0])
    # median gap (1.0 + 2.0) / 2 = 1.5 > cap 0.5: scaled by 1/3
    assert capped_range_increment(ll, 0.1, 0.5) == pytest.approx([0.0, -1 / 3, -2 / 3, -10 / 3])
    assert capped_range_increment(ll, 0.1, 5.0) == pytest.approx([0.0, -1.0, -2.0, -10.0])


def test_bad_inputs_are_clear_errors(setting):
    occupancy, _, smap, drive = setting
    with pytest.raises(LocalizationError, match="unknown localization method"):
        make_localizer("ekf", occupancy, smap, preset("lab"), np.random.default_rng(0))
    with pytest.raises(LocalizationError, match="needs a semantic map"):
        make_localizer("vlmgloc", occupancy, None, preset("lab"), np.random.default_rng(0))
    loc = make_localizer("amcl", occupancy, None, preset("lab"), np.random.default_rng(0))
    with pytest.raises(LocalizationError, match="odometry"):
        loc.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(LocalizationError, match="scan"):
        loc.step(np.zeros(3), scan=[1.0, 2.0])
    fcs = make_localizer("fcs", occupancy, smap, preset("lab"), np.random.default_rng(0))
    bad = world.SemanticObservation(None, np.zeros((2, 3)), "", 0.0)
    with pytest.raises(LocalizationError, match="class vector"):
        fcs.step(np.zeros(3), semantic=bad)


def test_delayed_descriptions_with_capture_offset_still_localize(setting):
    """A description applied 10 frames after its image, with the odometry since capture as
    ``capture_offset``, is evaluated where the particles stood at capture time."""
    from dataclasses import replace

    from vlmgloc.geometry import se2_relative

    occupancy, _, smap, drive = setting
    delay = 10
    delayed: list = [None] * len(drive.gt)
    for i, obs in enumerate(drive.observations):
        if obs is not None and i + delay < len(drive.gt):
            delta = se2_relative(drive.odom[i], drive.odom[i + delay])
            delayed[i + delay] = replace(obs, capture_offset=delta)
    late = world.Drive(drive.gt, drive.odom, drive.scans, delayed)
    loc = make_localizer("vlmgloc", occupancy, smap, preset("grocery"), np.random.default_rng(0))
    ok = converged_frames(world.run(loc, late), drive.gt)
    assert ok[:60].any() and ok[-60:].all()


def test_capture_offset_round_trip():
    from vlmgloc.filter.types import SemanticObservation

    obs = SemanticObservation(None, None, "", 0.0, capture_offset=np.array([1.0, 0.5, 0.3]))
    poses = np.array([[2.0, 1.0, 0.2], [-1.0, 4.0, -2.0]])
    np.testing.assert_allclose(obs.carried_forward(obs.poses_at_capture(poses)), poses, atol=1e-12)
    # at capture the robot was 1 m behind along its heading at the time (pure forward motion)
    forward = SemanticObservation(None, None, "", 0.0, capture_offset=np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(forward.poses_at_capture(np.array([[5.0, 2.0, np.pi / 2]])), [[5.0, 1.0, np.pi / 2]])
    still = SemanticObservation(None, None, "", 0.0)
    assert still.poses_at_capture(poses) is poses


def test_localizer_uses_the_configured_retrieval():
    from tests.fixtures.semantic_maps import random_map
    from vlmgloc.config import preset
    from vlmgloc.filter.vlm_gloc import make_localizer
    from vlmgloc.maps import OccupancyMap

    sm = random_map(np.random.default_rng(2))
    occ = OccupancyMap(np.zeros((40, 80), dtype=np.uint8), 0.25, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    for name, size, expected in (("lab", 300, "hnsw"), ("lab", 301, "exact"), ("paper-lab", 0, "exact")):
        cfg = preset(name)
        cfg.semantic.hnsw_min_strings = size
        loc = make_localizer("vlmgloc", occ, sm, cfg, rng)
        assert loc.semantic_map.retrieval == expected, (name, size)


def test_kernel_warm_up_runs_once_and_leaves_the_random_stream_alone(setting, monkeypatch):
    """The first localizer of a process loads the step's compiled kernels (with a generator of its
    own), so its estimates equal those of a localizer made after it with the same seed."""
    from vlmgloc.filter import mcl

    occupancy, _, smap, drive = setting
    monkeypatch.setattr(mcl, "_step_kernels_loaded", False)
    calls = []
    original = mcl.sample_motion_model_odometry
    monkeypatch.setattr(mcl, "sample_motion_model_odometry", lambda *a: calls.append(1) or original(*a))
    first = make_localizer("vlmgloc", occupancy, smap, preset("grocery"), np.random.default_rng(5))
    assert mcl._step_kernels_loaded and len(calls) == 1
    second = make_localizer("vlmgloc", occupancy, smap, preset("grocery"), np.random.default_rng(5))
    assert len(calls) == 1  # once per process
    runs = [[e.pose for e in world.run(loc, drive, stop=30)] for loc in (first, second)]
    assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(*runs))


def test_the_map_wide_best_cosine_is_searched_for_only_when_recovery_looks_at_it(setting, monkeypatch):
    """The recovery monitor compares the mode's cosine with the map's best; with no estimate yet
    (or recovery off) that search is skipped."""
    occupancy, _, smap, drive = setting

    def best_searches(config):
        loc = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(3))
        original, calls = loc.semantic_map.best_score, []

        def counting_best_score(query):
            calls.append(loc.last_estimate is not None and loc.last_estimate.pose is not None)
            return original(query)

        monkeypatch.setattr(loc.semantic_map, "best_score", counting_best_score)
        estimates = [e.pose for e in world.run(loc, drive, stop=60)]
        semantic_frames = [i for i, o in enumerate(drive.observations[:60]) if o is not None]
        return calls, estimates, semantic_frames

    config = preset("grocery")
    assert config.recovery.enabled
    calls, estimates, semantic_frames = best_searches(config)
    assert calls and all(calls)  # searched for, and only with an estimate to compare
    assert len(calls) < len(semantic_frames)  # the first semantic frames come before any estimate
    config.recovery.enabled = False
    assert best_searches(config)[0] == []


@pytest.mark.parametrize(("preset_name", "mode_share"), [("lab", 0.75), ("grocery", 0.5)])
def test_a_recovery_that_enters_at_once_leaves_the_mode_its_share_of_the_weight(setting, preset_name, mode_share):
    """A semantic trigger on a right mode that the confidence has not confirmed yet: the lab preset's
    candidates carry 25 % of the weight together (``recovery.inject_weight``), the grocery preset's the
    mean weight each, so half the particles take half the weight."""
    occupancy, _, smap, drive = setting
    loc = make_localizer("vlmgloc", occupancy, smap, preset(preset_name), np.random.default_rng(3))
    loc.initialize(drive.gt[0], np.diag([1e-4, 1e-4, 1e-5]), odom=drive.odom[0])
    assert not loc.confidence.held  # nothing confirmed yet: the candidates enter at once
    loc._recover(drive.observations[0].embedding, None)
    near = np.hypot(*(loc.particles.poses[:, :2] - drive.gt[0][:2]).T) < 0.1
    assert loc.info.recovered and loc.challenge is None
    assert loc.particles.weights()[near].sum() == pytest.approx(mode_share, abs=0.03)


@pytest.mark.parametrize(
    ("place_fit", "mode_fit", "enters"),
    [(-1.5, -0.1, False), (-0.15, -0.1, True), (-1.5, -0.9, True)],
)
def test_a_won_challenge_enters_unless_the_held_mode_fits_the_scan_and_the_winner_fits_it_worse(
    setting, place_fit, mode_fit, enters
):
    """A challenge that won on its summed evidence against a held mode: its candidates enter when the
    winner fits the latest scan about as well as the mode (0.05 per beam worse, within the 0.3 margin)
    or when the mode itself does not fit (-0.9 < -0.5); when the mode fits and the winner fits 1.4 per
    beam worse, the challenge is dropped and the cloud keeps its particles."""
    from vlmgloc.filter.recovery import Challenge

    occupancy, _, smap, drive = setting
    config = preset("grocery")
    loc = make_localizer("vlmgloc", occupancy, smap, config, np.random.default_rng(3))
    loc.initialize(drive.gt[0], np.diag([1e-4, 1e-4, 1e-5]), odom=drive.odom[0])
    loc.confidence.held = True
    far = np.tile(drive.gt[0] + [3.0, 0.0, 0.0], (8, 1))
    challenge = Challenge(far, np.zeros(8, dtype=np.int64), config.recovery)
    for _ in range(config.recovery.challenge_updates):
        challenge.add(np.full(8, 10.0), np.zeros(1), np.zeros(1), semantic=True)
    challenge.record_fit(np.full(8, place_fit), mode_fit)
    assert challenge.won
    loc.challenge = challenge
    before = loc.particles.poses.copy()
    loc._settle_challenge()
    assert loc.challenge is None
    assert loc.info.extra["challenge_vetoed"] == float(not enters)
    assert loc.info.recovered == enters
    assert np.array_equal(loc.particles.poses, before) != enters
