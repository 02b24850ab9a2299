"""Step records for observers: the mode covariance, records built from a real localizer, observer groups."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.data import Frame, Scan
from vlmgloc.steps import ObserverGroup, StepRecord, mode_covariance, scan_points_in_robot_frame, step_record


def test_mode_covariance_known_answer_and_wrapped_headings() -> None:
    center = np.array([1.0, 1.0, np.pi - 0.05])
    poses = np.array(
        [[0.9, 1.0, np.pi - 0.1], [1.1, 1.0, -np.pi + 0.1], [1.0, 1.2, np.pi], [1.0, 0.8, np.pi], [9.0, 9.0, 0.0]]
    )  # the last one is another mode, out of reach
    cov = mode_covariance(poses, np.array([0.25, 0.25, 0.25, 0.25, 10.0]), center, radius_m=1.0)
    assert cov[0, 0] == pytest.approx(0.005) and cov[1, 1] == pytest.approx(0.02) and cov[0, 1] == pytest.approx(0.0)
    # headings straddle +-pi: as differences to the centre they are -0.05, 0.15, 0.05, 0.05 (mean 0.05)
    assert cov[2, 2] == pytest.approx(np.mean(np.square([-0.1, 0.1, 0.0, 0.0])))
    assert mode_covariance(poses, np.ones(5), np.array([5.0, 5.0, 0.0]), radius_m=1.0) is None


def test_step_record_from_a_localizer() -> None:
    class Cloud:
        poses = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [5.0, 5.0, 0.0]])

        def weights(self):
            return np.full(4, 0.25)

    class Localizer:
        particles = Cloud()

    class Estimate:
        pose, converged, spread_m = np.array([0.05, 0.05, 0.0]), True, 0.1

    class Observation:
        text = "a shelf"

    scan = Scan(angle_min=0.0, angle_increment=np.pi / 2, range_max=10.0, ranges=[1.0, None, 2.0])
    frame = Frame(t=3.0, odom=(0, 0, 0), gt=(0.1, 0.0, 0.0), scan=scan, vlm={"latency_s": 2.5})
    rec = step_record(7, frame, Estimate(), Localizer(), Observation(), covariance_radius_m=1.0)
    assert rec.index == 7 and rec.t == 3.0 and rec.converged and rec.scene_text == "a shelf"
    assert rec.vlm_latency_s == 2.5 and rec.particles.shape == (4, 3) and rec.covariance.shape == (3, 3)
    assert rec.scan_points == pytest.approx(np.array([[1.0, 0.0], [-2.0, 0.0]]))
    assert list(rec.gt) == [0.1, 0.0, 0.0]
    quiet = step_record(0, Frame(t=0.0, odom=(0, 0, 0)), None)
    assert quiet.pose is None and quiet.particles is None and quiet.scene_text is None and quiet.vlm_latency_s is None
    assert scan_points_in_robot_frame(None) is None


def test_observer_group_closes_every_observer_even_when_one_fails() -> None:
    seen, closed = [], []

    class Good:
        def on_step(self, record):
            seen.append(record.index)

        def close(self):
            closed.append("good")

    class Bad(Good):
        def close(self):
            closed.append("bad")
            raise OSError("disk full")

    group = ObserverGroup([Bad(), Good()])
    group.on_step(StepRecord(0, 0.0))
    with pytest.raises(OSError, match="disk full"):
        group.close()
    assert seen == [0, 0] and closed == ["bad", "good"] and not ObserverGroup([])
