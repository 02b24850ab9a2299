import math

import numpy as np
import pytest

from tests.filter import world
from vlmgloc.config import preset
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.types import Estimate
from vlmgloc.geometry import se2_compose, wrap_angle
from vlmgloc.live import LiveLocalizer, LiveParams, LiveState, covariance_6x6

SCAN_DT = 0.2


@pytest.fixture(scope="module")
def setting():
    occupancy = world.build_map()
    encoder = world.HashingEncoder()
    smap = world.build_semantic_map(occupancy, encoder)
    drive = world.simulate_drive(occupancy, encoder, np.random.default_rng(1))
    return occupancy, smap, drive


def feed(live, drive, start=0, stop=None, t0=0.0, semantics=True):
    """Odometry at twice the scan rate (the midpoints interpolated), a scan per frame, semantics as images arrive."""
    out = []
    stop = len(drive.gt) if stop is None else stop
    for i in range(start, stop):
        t = t0 + i * SCAN_DT
        if i > start:
            mid = se2_compose(drive.odom[i - 1], 0.5 * world.se2_relative(drive.odom[i - 1], drive.odom[i]))
            live.on_odometry(t - SCAN_DT / 2, mid)
        live.on_odometry(t, drive.odom[i])
        if semantics and drive.observations[i] is not None:
            live.on_observation(t, drive.observations[i])
        out.append(live.on_scan(t, drive.scans[i]))
    return out


def position_error(pose, truth):
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1])


def test_global_localization_from_streams(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0))
    seen = []
    live.add_observer(seen.append)
    poses = feed(live, drive)
    assert len(seen) == len(poses) and seen[-1] is poses[-1]
    assert poses[0].state is LiveState.searching and poses[0].map_to_odom is None
    converged = [i for i, p in enumerate(poses) if p.state is LiveState.converged]
    assert converged and converged[0] < 60
    tail = poses[-60:]
    assert all(p.state is LiveState.converged for p in tail)
    for p, truth in zip(tail, drive.gt[-60:]):
        assert position_error(p.pose, truth) < 0.5
        assert abs(wrap_angle(p.pose[2] - truth[2])) < 0.3
        # the broadcast transform puts the odometry pose exactly on the estimate
        np.testing.assert_allclose(se2_compose(p.map_to_odom, p.odom), p.pose, atol=1e-9)
        eig = np.linalg.eigvalsh(p.covariance)
        assert eig.min() >= 0.0 and p.covariance[0, 0] < 0.25
        ros = np.array(p.covariance_6x6()).reshape(6, 6)
        assert ros[0, 0] == p.covariance[0, 0] and ros[5, 5] == p.covariance[2, 2] and ros[0, 5] == p.covariance[0, 2]
    assert any(p.semantic_applied for p in poses) and tail[-1].scene_text
    cloud, weights = live.particle_cloud()
    assert cloud.shape == (len(weights), 3) and abs(weights.sum() - 1.0) < 1e-9


def test_same_streams_same_answers(setting):
    occupancy, smap, drive = setting
    runs = []
    for _ in range(2):
        live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0, seed=4))
        runs.append([p.pose for p in feed(live, drive, stop=50)])
    assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(*runs))


def test_no_filter_step_without_motion_until_asked(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(update_min_d=0.25, update_min_a=0.2))
    live.on_odometry(0.0, [1.0, 1.0, 0.0])
    first = live.on_scan(0.0, drive.scans[0])
    assert first.updated  # the first scan always steps
    live.on_odometry(1.0, [1.1, 1.0, 0.05])  # 0.1 m, 0.05 rad: below both thresholds
    assert not live.on_scan(1.0, drive.scans[0]).updated
    live.nomotion_update()
    assert live.on_scan(1.0, drive.scans[0]).updated
    live.on_odometry(2.0, [1.1, 1.0, 0.3])  # a 0.25 rad turn
    assert live.on_scan(2.0, drive.scans[0]).updated


def test_initial_pose_tracks_and_relocalize_forgets(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0))
    live.on_odometry(0.0, drive.odom[0])
    cov = np.diag([0.09, 0.09, 0.03])
    live.set_initial_pose(drive.gt[0], covariance_6x6(cov))  # the ROS layout is accepted
    cloud, _ = live.particle_cloud()
    assert np.abs(cloud[:, :2].mean(axis=0) - drive.gt[0, :2]).max() < 0.05
    np.testing.assert_allclose(np.cov(cloud.T), cov, atol=0.01)
    poses = feed(live, drive, stop=30, semantics=False)  # range only: tracking from the given pose
    assert poses[-1].state is LiveState.converged
    assert all(position_error(p.pose, g) < 0.5 for p, g in zip(poses[5:], drive.gt[5:30]))
    live.relocalize()
    assert live.state is LiveState.searching
    after = live.on_scan(29 * SCAN_DT, drive.scans[29])
    assert after.updated and after.map_to_odom is None and after.state is LiveState.searching
    cloud, _ = live.particle_cloud()
    assert cloud[:, 0].std() > 3.0  # uniform over the 16 m x 10 m map again


def test_delayed_answers_are_applied_at_capture_time(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0, vlm_latency_s=0.6))
    poses = feed(live, drive)
    applied = [p for p in poses if p.semantic_applied]
    assert applied and all(0.6 - 1e-9 <= p.semantic_delay_s < 0.6 + SCAN_DT for p in applied)
    assert not poses[0].semantic_applied  # the first image's answer is not there yet at its own scan
    assert all(position_error(p.pose, g) < 0.5 for p, g in zip(poses[-40:], drive.gt[-40:]))


def test_scans_without_odometry_are_skipped(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"))
    assert live.on_scan(0.0, drive.scans[0]) is None
    live.on_odometry(1.0, [0.0, 0.0, 0.0])
    assert live.on_scan(0.5, drive.scans[0]) is None  # before the history
    assert live.on_scan(1.0 + 0.2, drive.scans[0]) is not None  # within odom_tolerance_s of the newest
    assert live.on_scan(1.0 + 1.0, drive.scans[0]) is None  # too far past it
    assert live.skipped_scans == 3
    with pytest.raises(LocalizationError):
        live.on_odometry(2.0, [0.0, float("nan"), 0.0])
    with pytest.raises(LocalizationError):
        live.set_initial_pose([1.0, 1.0, 0.0], np.diag([-1.0, 0.1, 0.1]))


def test_a_failing_observer_does_not_stop_the_loop(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"))
    calls = []

    def broken(_pose):
        calls.append(1)
        raise RuntimeError("viewer crashed")

    remove = live.add_observer(broken)
    live.on_odometry(0.0, drive.odom[0])
    assert live.on_scan(0.0, drive.scans[0]) is not None and calls == [1]
    remove()
    live.on_scan(0.0, drive.scans[0])
    assert calls == [1]


def _estimate(converged: bool) -> Estimate:
    return Estimate(np.zeros(3) if converged else None, 0.1 if converged else math.inf, converged, 100, 0.9)


def test_state_machine(setting):
    occupancy, smap, _ = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(lost_after_updates=3))
    states = []
    for converged, recovered in [
        (False, False),
        (True, False),
        (False, False),
        (False, False),
        (False, False),
        (True, False),
        (True, True),
        (False, False),
        (True, False),
    ]:
        live.filter.info.recovered = recovered
        live._advance_state(_estimate(converged))
        states.append(live.state.value)
    assert states == [
        "searching",
        "converged",
        "converged",
        "converged",
        "lost",
        "converged",
        "recovering",
        "recovering",
        "converged",
    ]
