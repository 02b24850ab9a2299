"""Finite but impossible inputs to the live core: absurd odometry, huge initial covariances, NaN stamps,
out-of-order images; and ``lost`` recovering by itself."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

import vlmgloc.live.core as live_module
from tests.live.streams import SCAN_DT, feed, position_error
from vlmgloc.config import preset
from vlmgloc.errors import ConfigError, LocalizationError
from vlmgloc.filter.particles import ParticleSet
from vlmgloc.live import LiveLocalizer, LiveParams, LiveState
from vlmgloc.live.odometry_buffer import ODOM_RESET_SAMPLES, OdometryBuffer
from vlmgloc.live.queue import InlinePerception, ThreadedPerception


def test_impossible_odometry_is_refused_with_one_line_and_the_history_kept(caplog):
    caplog.set_level(logging.WARNING)
    odo = OdometryBuffer()
    odo.add(0.0, np.array([1.0, 2.0, 0.0]))
    odo.add(0.1, np.array([1.05, 2.0, 0.0]))
    assert odo.add(0.2, np.array([1e12, -1e12, 0.0])) is False  # beyond 1e7 m
    assert odo.add(0.3, np.array([500.0, 2.0, 0.0])) is False  # 499 m in 0.2 s: 2,500 m/s
    assert odo.add(0.4, np.array([1.1, 2.0, float("nan")])) is False
    assert odo.add(float("nan"), np.array([1.1, 2.0, 0.0])) is False
    assert odo.refused == 4 and len(odo) == 2 and odo.latest[0] == 0.1
    np.testing.assert_allclose(odo.at(0.1), [1.05, 2.0, 0.0])
    assert odo.at(float("nan")) is None
    assert odo.add(0.5, np.array([1.2, 2.0, 0.1])) is False and len(odo) == 3  # plausible again: stored
    lines = [r.getMessage() for r in caplog.records]
    assert any("more than 1e+07 m" in line for line in lines) and any("faster than 50 m/s" in line for line in lines)
    assert all("\n" not in line for line in lines)


def test_an_odometry_restart_elsewhere_is_taken_after_consistent_samples_but_garbage_never_is():
    odo = OdometryBuffer()
    odo.add(0.0, np.array([1000.0, 1000.0, 0.0]))
    rng = np.random.default_rng(0)
    for i in range(1, 30):  # garbage: each far from the last and from each other
        assert odo.add(0.1 * i, rng.uniform(-1e6, 1e6, 3)) is False
    assert len(odo) == 1
    restarted = [odo.add(3.0 + 0.1 * i, np.array([0.01 * i, 0.0, 0.0])) for i in range(ODOM_RESET_SAMPLES)]
    assert restarted == [False] * (ODOM_RESET_SAMPLES - 1) + [True]  # the driver re-zeroed its odometry
    assert len(odo) == ODOM_RESET_SAMPLES and odo.latest[1][0] == pytest.approx(0.01 * (ODOM_RESET_SAMPLES - 1))


def test_one_absurd_odometry_sample_does_not_lose_the_pose(setting, caplog):
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0))
    feed(live, drive, stop=120)
    assert live.state is LiveState.converged
    caplog.set_level(logging.WARNING)
    live.on_odometry(119 * SCAN_DT + 0.05, [1e12, -1e12, 0.0])
    live.on_odometry(119 * SCAN_DT + 0.06, [4e5, 3.0, 0.0])
    poses = feed(live, drive, start=120, t0=0.0)
    assert live.odometry.refused == 2 and live.relocalizations == 0
    assert all(p.state is LiveState.converged for p in poses)
    assert max(position_error(p.pose, g) for p, g in zip(poses, drive.gt[120:])) < 0.5
    assert sum("odometry" in r.getMessage() for r in caplog.records) == 2


def test_an_initial_covariance_bigger_than_the_map_is_a_clear_error(setting):
    occupancy, smap, _ = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"))
    with pytest.raises(LocalizationError, match="more than the map's diagonal squared"):
        live.set_initial_pose([1.0, 1.0, 0.0], np.diag([1e300, 1e300, 0.1]))
    with pytest.raises(ConfigError, match="NaN or infinite"):
        live.set_initial_pose([1.0, 1.0, 0.0], np.diag([math.inf, 0.1, 0.1]))
    w, h = occupancy.size_m
    live.set_initial_pose([1.0, 1.0, 0.0], np.diag([0.9 * (w * w + h * h), 0.1, 1e6]))  # wide but possible
    assert np.isfinite(live.particle_cloud()[0]).all()


def lose_the_cloud(live: LiveLocalizer) -> None:
    """What one absurd odometry sample did before it was refused: every particle far off the map."""
    n = live.config.particles.max_particles
    far = np.random.default_rng(0).normal([1e6, -1e6, 0.0], [0.1, 0.1, 0.05], (n, 3))
    live.filter.particles = ParticleSet.uniform_weights(far)


@pytest.mark.parametrize("mechanism", [True, False], ids=["relocalizes", "without-it-stays-lost"])
def test_lost_recovers_by_itself(setting, mechanism, monkeypatch, caplog):
    occupancy, smap, drive = setting
    if not mechanism:
        monkeypatch.setattr(live_module, "RELOCALIZE_AFTER_LOST_UPDATES", 10**9)
    config = preset("grocery")
    config.recovery.enabled = False  # the filter's own injection off: only the live core can help
    live = LiveLocalizer(occupancy, smap, config, params=LiveParams(vlm_period_s=0.0))
    feed(live, drive, stop=120)
    lose_the_cloud(live)
    caplog.set_level(logging.WARNING)
    poses = feed(live, drive, start=120)
    states = [p.state for p in poses]
    assert LiveState.lost in states
    if not mechanism:
        assert states[-1] is LiveState.lost and live.relocalizations == 0
        return
    assert live.relocalizations == 1 and "starting global localization over" in caplog.text
    assert all(s is LiveState.converged for s in states[-40:])
    # every step says why it is not converged, the one that restarted the search too
    assert all((p.withheld is None) == (p.state is LiveState.converged) for p in poses if p.updated)
    assert max(position_error(p.pose, g) for p, g in zip(poses[-40:], drive.gt[-40:])) < 0.5


def test_a_nan_scan_stamp_and_a_nan_image_stamp_are_skipped_with_a_warning(setting, caplog):
    occupancy, smap, drive = setting
    caplog.set_level(logging.WARNING)
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0))
    feed(live, drive, stop=5)
    assert live.on_scan(float("nan"), drive.scans[5]) is None
    assert live.skipped_scans == 1 and "scan at nan s" in caplog.text
    assert live.on_observation(float("nan"), drive.observations[0]) is False
    assert live.perception.counts.bad_stamps == 1
    assert feed(live, drive, start=5, stop=10)[-1] is not None  # goes on
    threaded = ThreadedPerception(period_s=1.0, max_age_s=5.0)
    try:
        assert threaded.submit(float("nan"), lambda: drive.observations[0]) is False
        assert threaded.submit(3.0, lambda: drive.observations[0]) is True  # the limit is not broken by NaN
        assert threaded.submit(3.5, lambda: drive.observations[0]) is False
    finally:
        threaded.close()


def test_out_of_order_image_stamps_do_not_reset_the_rate_limit():
    queue = InlinePerception(period_s=1.0, max_age_s=5.0)
    stamps = [0.0, 1.0, 0.95, 1.5, 2.0, 1.97, 2.5, 3.0]
    accepted = [s for s in stamps if queue.submit(s, lambda: None)]
    assert accepted == [0.0, 1.0, 2.0, 3.0]
    assert queue.submit(-5.0, lambda: None)  # a jump back of seconds: time restarted, the limit starts over
    jittered = np.arange(0.0, 20.0, 0.05) + np.random.default_rng(0).uniform(-0.2, 0.2, 400)
    queue = InlinePerception(period_s=1.0, max_age_s=5.0)
    sent = sum(queue.submit(float(s), lambda: None) for s in jittered)
    assert sent <= 21  # 20 s of images at one per second, however they arrive


def test_a_tight_mode_in_free_space_is_never_wiped_for_being_unconfirmed(setting, monkeypatch):
    """lost only because the confidence rule withholds `converged`: the pose is kept, not restarted."""
    occupancy, smap, drive = setting
    live = LiveLocalizer(occupancy, smap, preset("grocery"), params=LiveParams(vlm_period_s=0.0))
    feed(live, drive, stop=120)
    step = live.filter.step

    def never_confirmed(*args, **kwargs):
        return dataclasses.replace(step(*args, **kwargs), converged=False)

    monkeypatch.setattr(live.filter, "step", never_confirmed)
    poses = feed(live, drive, start=120)
    assert poses[-1].state is LiveState.lost and live.relocalizations == 0
    assert position_error(poses[-1].pose, drive.gt[-1]) < 0.5
