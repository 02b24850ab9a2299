"""Trust metrics from a run's files: states.jsonl + estimate TUM against ground truth."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from tests.eval.synthetic import trust_run
from vlmgloc.data.states import FrameState, states_path, write_states
from vlmgloc.data.tum import Trajectory, write_tum
from vlmgloc.errors import TrajectoryError
from vlmgloc.eval.metrics import trust_metrics
from vlmgloc.eval.trust import trust_metrics_of_files, trust_of_estimates, trust_of_run
from vlmgloc.filter.types import Estimate


def _write_run(tmp_path, t, est, converged, cov):
    """The run's OUT.tum (frames with a pose) and OUT.states.jsonl (every frame)."""
    estimate = tmp_path / "run.tum"
    posed = np.all(np.isfinite(est), axis=1)
    write_tum(estimate, t[posed], est[posed])
    states = [
        FrameState(
            float(t[i]),
            "converged" if converged[i] else "searching",
            est[i] if posed[i] else None,
            cov[i] if np.isfinite(cov[i]).all() else None,
        )
        for i in range(len(t))
    ]
    write_states(states_path(estimate), states)
    return estimate


def test_files_give_the_same_numbers_as_the_arrays(tmp_path) -> None:
    t, est, gt, converged, cov = trust_run()
    estimate = _write_run(tmp_path, t, est, converged, cov)
    expected = trust_metrics(t, est, gt, converged, cov)
    assert trust_metrics_of_files(estimate, None, Trajectory(t, gt)) == expected
    write_tum(tmp_path / "gt.tum", t, gt)
    assert trust_metrics_of_files(None, states_path(estimate), tmp_path / "gt.tum") == expected


def test_ground_truth_at_another_rate_is_interpolated(tmp_path, caplog) -> None:
    t, est, gt, converged, cov = trust_run()
    estimate = _write_run(tmp_path, t, est, converged, cov)
    fine_t = np.arange(0.0, 8.01, 0.25)  # 4 Hz along x, ending at 8 s: frame 9 has no ground truth
    fine = Trajectory(fine_t, np.column_stack([fine_t, np.zeros_like(fine_t), np.zeros_like(fine_t)]))
    with caplog.at_level(logging.WARNING):
        m = trust_metrics_of_files(estimate, None, fine, tolerance_s=0.05)
    assert "1 of 10 frames" in caplog.text
    assert m == trust_metrics(t[:9], est[:9], gt[:9], converged[:9], cov[:9])
    with pytest.raises(TrajectoryError, match="no frame lies within the ground truth"):
        trust_metrics_of_files(estimate, None, Trajectory([100.0, 101.0], np.zeros((2, 3))))


def test_estimate_from_another_run_is_refused(tmp_path) -> None:
    t, est, gt, converged, cov = trust_run()
    estimate = _write_run(tmp_path, t, est, converged, cov)
    posed = np.all(np.isfinite(est), axis=1)
    moved = est[posed].copy()
    moved[2, 0] += 0.5
    write_tum(estimate, t[posed], moved)
    with pytest.raises(TrajectoryError, match="differs from .*not the same run"):
        trust_metrics_of_files(estimate, None, Trajectory(t, gt))
    write_tum(estimate, t[posed][:-1], est[posed][:-1])
    with pytest.raises(TrajectoryError, match="7 estimate poses but 8 frames"):
        trust_metrics_of_files(estimate, None, Trajectory(t, gt))
    write_tum(estimate, t[posed] + 0.5, est[posed])
    with pytest.raises(TrajectoryError, match="has no frame with a pose"):
        trust_metrics_of_files(estimate, None, Trajectory(t, gt))
    with pytest.raises(TrajectoryError, match="states file not found"):
        trust_metrics_of_files(tmp_path / "other.tum", None, Trajectory(t, gt))
    with pytest.raises(TrajectoryError, match="need a states file"):
        trust_metrics_of_files(None, None, Trajectory(t, gt))


def _estimates(est, converged, cov) -> list[Estimate]:
    return [
        Estimate(
            None if np.isnan(e).any() else e,
            0.1,
            bool(c),
            100,
            0.9,
            None if np.isnan(k).any() else k,
        )
        for e, c, k in zip(est, converged, cov)
    ]


def test_an_evaluation_run_prefers_its_states_file(tmp_path) -> None:
    t, est, gt, converged, cov = trust_run()
    per_frame = _estimates(est, converged, cov)
    expected = trust_metrics(t, est, gt, converged, cov)
    assert trust_of_estimates(t, gt, per_frame) == expected
    estimate = tmp_path / "run.tum"
    assert trust_of_run(estimate, t, gt) is None  # no states file, no per-frame answers
    assert trust_of_run(estimate, t, gt, per_frame) == expected  # the filter's own answers
    _write_run(tmp_path, t, est, np.ones(10, dtype=bool), cov)  # the published states say converged throughout
    from_states = trust_of_run(estimate, t, gt, per_frame)
    assert from_states is not None and from_states.confident_frames == 10
