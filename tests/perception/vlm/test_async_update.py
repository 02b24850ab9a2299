"""Delayed semantic measurements: the SE(2) bookkeeping and the update scheduler."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.geometry import se2_compose
from vlmgloc.perception.vlm.async_update import (
    AsyncSemanticUpdater,
    capture_time_poses,
    carry_forward,
    odometry_increment,
)


def test_increment_by_hand():
    # Facing +y at (1, 1), the robot drives 2 m forward and turns left by 90 degrees.
    delta = odometry_increment([1.0, 1.0, np.pi / 2], [1.0, 3.0, np.pi])
    assert delta == pytest.approx([2.0, 0.0, np.pi / 2])


def test_capture_poses_undo_the_motion_for_every_particle(rng):
    odom_capture = np.array([0.3, -1.0, 0.4])
    odom_now = np.array([2.0, 0.5, 1.9])
    delta = odometry_increment(odom_capture, odom_now)
    truth_capture = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    truth_now = se2_compose(truth_capture, delta)
    recovered = capture_time_poses(truth_now, delta)
    assert np.allclose(recovered[:, :2], truth_capture[:, :2])
    assert np.allclose(np.cos(recovered[:, 2] - truth_capture[:, 2]), 1.0)
    assert np.allclose(carry_forward(recovered, delta), truth_now)


def test_no_motion_is_identity(rng):
    poses = np.column_stack([rng.normal(size=(5, 2)), rng.uniform(-3, 3, 5)])
    delta = odometry_increment([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert np.allclose(delta, 0.0)
    assert np.allclose(capture_time_poses(poses, delta)[:, :2], poses[:, :2])


def test_a_particle_ahead_is_judged_where_it_was():
    # Particle facing +x at (5, 0) now; robot drove 1 m straight since capture -> it was at (4, 0).
    delta = odometry_increment([0, 0, 0], [1, 0, 0])
    assert capture_time_poses([[5.0, 0.0, 0.0]], delta)[0] == pytest.approx([4.0, 0.0, 0.0])
    # Facing +y, the same 1 m straight means it was 1 m lower.
    assert capture_time_poses([[5.0, 0.0, np.pi / 2]], delta)[0] == pytest.approx([5.0, -1.0, np.pi / 2])


def test_simulated_latency_releases_results_in_data_time():
    calls = []
    updater = AsyncSemanticUpdater(lambda p: calls.append(p) or f"seen {p}", latency_s=2.0)
    assert updater.submit("img0", stamp=10.0, odom=[0, 0, 0])
    assert not updater.submit("img1", stamp=10.5, odom=[0, 0, 0]), "one call in flight at a time"
    assert updater.poll(11.9, [1, 0, 0]) == [] and calls == []
    (result,) = updater.poll(12.0, [2, 0, 0])
    assert result.value == "seen img0" and result.delay_s == pytest.approx(2.0)
    assert result.increment == pytest.approx([2.0, 0.0, 0.0])
    assert not updater.busy and updater.submit("img2", 12.0, [2, 0, 0])


def test_zero_latency_is_ready_at_once_and_failures_are_dropped():
    def describe(p: str) -> str:
        if p == "bad":
            raise RuntimeError("VLM said no")
        return p.upper()

    updater = AsyncSemanticUpdater(describe, latency_s=0.0, max_in_flight=2)
    updater.submit("bad", 1.0, [0, 0, 0])
    updater.submit("ok", 1.0, [0, 0, 0])
    results = updater.poll(1.0, [0, 0, 0])
    assert [r.value for r in results] == ["OK"] and updater.dropped == 1


def test_threaded_jobs_come_back_when_done():
    gate = threading.Event()
    updater = AsyncSemanticUpdater(lambda p: (gate.wait(5), p)[1])
    updater.submit("frame", 0.0, [0, 0, 0])
    assert updater.poll(0.1, [0, 0, 0]) == []
    gate.set()
    for _ in range(200):
        results = updater.poll(0.2, [0.5, 0, 0])
        if results:
            break
        threading.Event().wait(0.01)
    assert results[0].value == "frame" and results[0].increment[0] == pytest.approx(0.5)
    updater.close()


def test_bad_settings():
    with pytest.raises(ConfigError):
        AsyncSemanticUpdater(str, latency_s=-1.0)
    with pytest.raises(ConfigError):
        AsyncSemanticUpdater(str, max_in_flight=0)
