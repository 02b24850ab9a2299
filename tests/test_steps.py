"""Step records for observers: records built from a real localizer, observer groups."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.data import Frame, Scan
from vlmgloc.steps import ObserverGroup, StepRecord, scan_points_in_robot_frame, step_record


def test_step_record_from_a_localizer() -> None:
    class Cloud:
        poses = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [5.0, 5.0, 0.0]])

        def weights(self):
            return np.full(4, 0.25)

    class Localizer:
        particles = Cloud()

    class Estimate:
        pose, converged, spread_m = np.array([0.05, 0.05, 0.0]), True, 0.1
        covariance = np.diag([0.01, 0.02, 0.03])

    scan = Scan(angle_min=0.0, angle_increment=np.pi / 2, range_max=10.0, ranges=[1.0, None, 2.0])
    frame = Frame(t=3.0, odom=(0, 0, 0), gt=(0.1, 0.0, 0.0), scan=scan, vlm={"latency_s": 2.5})
    rec = step_record(7, frame, Estimate(), Localizer(), "a shelf")
    assert rec.index == 7 and rec.t == 3.0 and rec.converged and rec.scene_text == "a shelf"
    assert rec.vlm_latency_s == 2.5 and rec.particles.shape == (4, 3)
    assert rec.covariance is Estimate.covariance  # the estimate's own claim, not recomputed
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
