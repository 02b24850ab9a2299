import dataclasses
import math

import numpy as np
import pytest

from tests.filter import world
from tests.live.streams import SCAN_DT, feed, position_error
from vlmgloc.config import preset
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.types import Estimate, SemanticObservation
from vlmgloc.geometry import se2_compose, wrap_angle
from vlmgloc.live import LiveLocalizer, LiveParams, LiveState, covariance_6x6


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


def test_the_seed_is_a_constructor_argument(setting):
    occupancy, smap, drive = setting
    runs = []
    for params, seed in ((LiveParams(seed=7), None), (LiveParams(seed=0), 7), (LiveParams(seed=7), 8)):
        live = LiveLocalizer(occupancy, smap, preset("grocery"), params=params, seed=seed)
        runs.append(np.array([p.pose if p.pose is not None else [np.nan] * 3 for p in feed(live, drive, stop=25)]))
    np.testing.assert_array_equal(runs[0], runs[1])  # seed=7 wins over params.seed
    assert not np.array_equal(runs[0], runs[2], equal_nan=True)


def test_amcl_has_one_gate_the_live_cores_with_nav2_defaults(setting):
    """AMCL steps (motion + range update) only after update_min_d / update_min_a, nav2's 0.25 m / 0.2 rad
    from config.gate; AmclLocalizer itself weighs the scan at every step it is given."""
    occupancy, _, drive = setting
    config = preset("grocery")
    live = LiveLocalizer(occupancy, None, config, params=LiveParams(method="amcl"))
    assert (live.update_min_d, live.update_min_a) == (0.25, 0.2)
    start = np.array([2.0, 2.0, 0.0])
    live.on_odometry(0.0, start)
    assert live.on_scan(0.0, drive.scans[0]).updated
    cloud, weights = live.particle_cloud()
    for i, (dx, dth) in enumerate([(0.1, 0.0), (0.2, 0.1), (0.24, 0.19)], start=1):
        live.on_odometry(float(i), start + [dx, 0.0, dth])
        pose = live.on_scan(float(i), drive.scans[i])
        assert not pose.updated  # below both thresholds: no range update, the cloud untouched
        now, now_w = live.particle_cloud()
        np.testing.assert_array_equal(now, cloud)
        np.testing.assert_array_equal(now_w, weights)
    live.on_odometry(4.0, start + [0.26, 0.0, 0.0])
    assert live.on_scan(4.0, drive.scans[4]).updated and live.filter.info.range_beta == 1.0
    live.on_odometry(5.0, start + [0.26, 0.0, 0.25])  # a turn alone also steps
    assert live.on_scan(5.0, drive.scans[5]).updated
    # the config knob is the gate; no second gate inside the filter
    tight = LiveLocalizer(
        occupancy, None, preset("grocery", gate={"amcl_update_min_d": 0.0}), params=LiveParams(method="amcl")
    )
    amcl = tight.filter
    for i in range(3):
        amcl.step(start + [0.01 * i, 0.0, 0.0], drive.scans[i])
        assert amcl.info.range_beta == 1.0  # every step weighs the scan
    assert (
        LiveLocalizer(occupancy, None, config, params=LiveParams(method="amcl", update_min_d=0.5)).update_min_d == 0.5
    )


def test_semantic_methods_step_every_frame_by_default(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"))
    assert (live.update_min_d, live.update_min_a) == (0.0, 0.0)
    assert all(p.updated for p in feed(live, drive, stop=20))


def test_annotations_follow_the_semantic_interval_and_are_never_rate_limited(setting):
    occupancy, smap, _ = setting

    class Perceiver:
        def observation(self, annotation, stamp):
            return SemanticObservation(None, None, annotation["text"], stamp)

    config = preset("grocery", semantic={"semantic_interval": 3})
    live = LiveLocalizer(occupancy, smap, config, Perceiver(), LiveParams(vlm_period_s=10.0))
    applied = []
    for i in range(10):
        t = 0.2 * i
        live.on_odometry(t, [1.0 + 0.01 * i, 1.0, 0.0])
        offered = live.on_annotation(t, {"text": f"frame {i}"})
        pose = live.on_scan(t, None)
        assert offered == (i % 3 == 0) and pose.semantic_applied == offered and pose.updated
        if pose.semantic_applied:
            applied.append(pose.scene_text)
    assert applied == ["frame 0", "frame 3", "frame 6", "frame 9"]  # the 1st, 4th, 7th, 10th annotation
    assert live.perception.counts.rate_limited == 0


def test_between_steps_the_pose_follows_odometry(setting):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(update_min_d=5.0, update_min_a=5.0))
    live.on_odometry(0.0, drive.odom[0])
    live.set_initial_pose(drive.gt[0], np.diag([0.01, 0.01, 0.005]))
    first = live.on_scan(0.0, drive.scans[0])
    assert first.updated and first.pose is not None
    for i in range(1, 6):
        live.on_odometry(i * SCAN_DT, drive.odom[i])
        pose = live.on_scan(i * SCAN_DT, drive.scans[i])
        assert not pose.updated
        expected = se2_compose(first.pose, world.se2_relative(drive.odom[0], drive.odom[i]))
        np.testing.assert_allclose(pose.pose, expected, atol=1e-12)
        assert pose.covariance is first.covariance


def test_no_pose_is_published_while_the_mode_does_not_lead_its_competitor(setting):
    """The recommended presets withhold a pose whose mode holds under ``estimate.min_mode_lead`` times its
    competitor's weight, also between filter updates; the paper presets publish any mode."""
    occupancy, smap, _ = setting
    undecided = Estimate(np.array([1.0, 2.0, 0.0]), 0.3, False, 100, 0.5, np.eye(3), 0.4)
    leading = dataclasses.replace(undecided, mode_weight=0.8, competing_weight=0.1)
    for name, shown in (("lab", False), ("grocery", False), ("paper-lab", True), ("paper-grocery", True)):
        live = LiveLocalizer(occupancy, smap, preset(name))
        answer = live._answer(0.0, np.zeros(3), undecided, True, None, None, 0.0, 0.0)
        assert (answer.pose is not None, answer.covariance is not None) == (shown, shown), name
        carried = live._answer(0.2, np.zeros(3), undecided, False, None, None, 0.0, 0.0)
        assert (carried.pose is not None) == shown, name
        answer = live._answer(0.4, np.zeros(3), leading, True, None, None, 0.0, 0.0)
        np.testing.assert_allclose(answer.pose, [1.0, 2.0, 0.0])
