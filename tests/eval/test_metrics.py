"""Metrics on hand-made trajectories with known answers, and a cross-check against evo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.eval.synthetic import trust_run
from vlmgloc.data.tum import write_tum
from vlmgloc.errors import TrajectoryError
from vlmgloc.eval.metrics import (
    aggregate,
    aggregate_sweep,
    convergence_mask,
    success_curve,
    threshold_sweep,
    trajectory_metrics,
    translation_ate,
    within_cutoff,
)


def straight(n: int = 101) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth along x at 0.1 m per frame, 1 s per frame, heading 0."""
    t = np.arange(n, dtype=float)
    gt = np.column_stack([0.1 * t, np.zeros(n), np.zeros(n)])
    return t, gt


def offset(gt: np.ndarray, dx: float = 0.0, dy: float = 0.0, dtheta: float = 0.0) -> np.ndarray:
    est = gt.copy()
    est[:, 0] += dx
    est[:, 1] += dy
    est[:, 2] += dtheta
    return est


def test_converges_at_frame_k_and_stays() -> None:
    t, gt = straight()
    est = offset(gt, dx=5.0)
    k = 30
    est[k:] = offset(gt[k:], dy=0.3, dtheta=0.1)
    m = trajectory_metrics(est, gt, t)
    assert m.global_success and m.first_converged == k
    assert m.time_to_converge_s == pytest.approx(30.0)
    assert m.g_error == pytest.approx((0.3, 0.1))
    assert m.w_ate == pytest.approx((0.3, 0.1))
    assert m.w_coverage == 1.0
    assert m.tracking_success and m.tracking_start == k
    assert m.t_ate == pytest.approx((0.3, 0.1))
    assert m.ate_tracking_success


def test_never_converges() -> None:
    t, gt = straight()
    m = trajectory_metrics(offset(gt, dx=2.0), gt, t)
    assert not m.global_success and not m.tracking_success
    assert m.first_converged is None and m.g_error is None and m.w_ate is None and m.t_ate is None
    assert m.time_to_converge_s is None


def test_converges_then_diverges() -> None:
    t, gt = straight()
    est = offset(gt, dx=3.0)
    est[10:60] = offset(gt[10:60], dx=0.4)
    m = trajectory_metrics(est, gt, t)
    assert m.global_success and m.first_converged == 10
    assert m.g_error == pytest.approx((0.4, 0.0))
    # W-ATE from frame 10 to the end: 50 frames at 0.4 m, 41 at 3.0 m.
    expected = math.sqrt((50 * 0.4**2 + 41 * 3.0**2) / 91)
    assert m.w_ate[0] == pytest.approx(expected)
    assert not m.tracking_success and m.tracking_start is None and m.t_ate is None
    assert not m.ate_tracking_success


def test_converges_after_the_cutoff_is_a_failure() -> None:
    t, gt = straight(101)  # 0..100 s: the cutoff is 95 s
    est = offset(gt, dx=3.0)
    est[96:] = gt[96:]
    m = trajectory_metrics(est, gt, t)
    assert m.first_converged == 96
    assert not m.global_success and not m.tracking_success
    assert m.g_error is None and m.t_ate is None
    est[95:] = gt[95:]
    m = trajectory_metrics(est, gt, t)
    assert m.global_success and m.tracking_success and m.tracking_start == 95


def test_cutoff_uses_time_not_frame_index() -> None:
    # 60 frames in the first 10 s, then 40 frames over the next 90 s: frame 60 is at 10 % of the time
    # (inside the cutoff), frame 97 is past 95 % of the time even though it is the 98th frame of 100.
    t = np.concatenate([np.linspace(0.0, 9.9, 60), np.linspace(10.0, 100.0, 40)])
    inside = within_cutoff(len(t), t)
    assert inside[60] and not inside[-2]
    assert within_cutoff(100)[94] and not within_cutoff(100)[95]  # index-based: 94/99 <= 0.95 < 95/99


def test_nan_estimates_are_not_converged_and_skipped_in_w_ate() -> None:
    t, gt = straight()
    est = gt.copy()
    est[:5] = np.nan
    est[50:55] = np.nan
    m = trajectory_metrics(est, gt, t)
    assert m.first_converged == 5 and m.global_success
    assert m.w_ate == pytest.approx((0.0, 0.0))
    assert m.w_coverage == pytest.approx(91 / 96)
    assert m.tracking_start == 55 and m.tracking_success
    assert m.n_estimated == 91
    est[-1] = np.nan
    assert not trajectory_metrics(est, gt, t).tracking_success


def test_heading_error_wraps_around_pi() -> None:
    t, gt = straight(11)
    gt[:, 2] = math.pi - 0.05
    est = gt.copy()
    est[:, 2] = -math.pi + 0.05  # 0.1 rad away across the wrap, not 2 pi - 0.1
    m = trajectory_metrics(est, gt, t)
    assert m.global_success and m.g_error[1] == pytest.approx(0.1)
    est[:, 2] = gt[:, 2] + math.pi / 4 + 0.01
    assert not convergence_mask(est, gt).any()
    est[:, 2] = gt[:, 2] - math.pi / 4 + 0.01
    assert convergence_mask(est, gt).all()


def test_thresholds_are_strict() -> None:
    _, gt = straight(5)
    assert not convergence_mask(offset(gt, dx=0.7), gt).any()
    assert convergence_mask(offset(gt, dx=0.699), gt).all()


def test_threshold_sweep_translation_only_and_joint() -> None:
    t, gt = straight()
    est = offset(gt, dx=0.75, dtheta=math.pi / 2)  # translation 0.75 m, heading mirrored-ish
    sweep = threshold_sweep(est, gt, t)
    assert sweep["translation_only"]["0.7"] == {"global": False, "tracking": False}
    assert sweep["translation_only"]["0.8"] == {"global": True, "tracking": True}
    assert sweep["translation_only"]["0.9"] == {"global": True, "tracking": True}
    assert all(cell == {"global": False, "tracking": False} for cell in sweep["joint"].values())
    summary = aggregate_sweep([sweep, threshold_sweep(gt.copy(), gt, t)])
    assert summary["translation_only"]["0.7"]["global"] == 0.5
    assert summary["translation_only"]["0.8"]["tracking"] == 1.0
    assert summary["joint"]["0.9"]["global"] == 0.5


def test_aggregate_means_and_nulls() -> None:
    t, gt = straight()
    good = trajectory_metrics(offset(gt, dx=0.2, dtheta=0.1), gt, t)
    also_good = trajectory_metrics(offset(gt, dx=0.4, dtheta=0.3), gt, t)
    bad = trajectory_metrics(offset(gt, dx=5.0), gt, t)
    s = aggregate([good, also_good, bad, bad])
    assert s.global_success == 0.5 and s.tracking_success == 0.5 and s.runs == 4
    assert s.g_error == pytest.approx([0.3, 0.2])
    assert s.t_ate == pytest.approx([0.3, 0.2])
    none = aggregate([bad, bad])
    assert none.global_success == 0.0 and none.g_error is None and none.w_ate is None and none.t_ate is None
    assert none.time_to_converge_s is None
    empty = aggregate([])
    assert empty.runs == 0 and empty.global_success is None


def test_metrics_round_trip_through_dict() -> None:
    t, gt = straight()
    m = trajectory_metrics(offset(gt, dx=0.2), gt, t)
    assert type(m).from_dict(m.to_dict()) == m


def test_bad_input_is_a_clear_error() -> None:
    _, gt = straight(10)
    with pytest.raises(TrajectoryError, match="10 ground-truth"):
        trajectory_metrics(np.zeros((9, 3)), gt)
    with pytest.raises(TrajectoryError, match=r"\(N, 3\)"):
        trajectory_metrics(np.zeros((10, 2)), gt)
    with pytest.raises(TrajectoryError, match="non-decreasing"):
        trajectory_metrics(gt, gt, t=np.arange(10)[::-1])


def test_success_curve_counts_first_convergences() -> None:
    grid, share = success_curve([1.0, 3.0, None, None], horizon_s=4.0, n_points=5)
    assert grid.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert share.tolist() == [0.0, 0.25, 0.25, 0.5, 0.5]


def test_translation_ate_matches_evo_ape(tmp_path) -> None:
    evo_metrics = pytest.importorskip("evo.core.metrics")
    from evo.core import sync
    from evo.tools import file_interface

    rng = np.random.default_rng(7)
    t, gt = straight(200)
    gt[:, 1] = np.sin(0.05 * t)
    gt[:, 2] = rng.uniform(-np.pi, np.pi, len(t))
    est = gt + np.column_stack([rng.normal(0, 0.3, len(t)), rng.normal(0, 0.3, len(t)), rng.normal(0, 0.2, len(t))])
    est[:20] = np.nan  # frames before the first estimate are absent from the TUM file
    keep = np.all(np.isfinite(est), axis=1)
    write_tum(tmp_path / "gt.tum", t, gt)
    write_tum(tmp_path / "est.tum", t[keep], est[keep])
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    est_traj = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    ref, est_traj = sync.associate_trajectories(ref, est_traj)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est_traj))
    evo_rmse = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    assert translation_ate(est, gt) == pytest.approx(evo_rmse, abs=1e-5)
    rot = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_rad)
    rot.process_data((ref, est_traj))
    ours = trajectory_metrics(est, gt, t, t_thresh=1e9, r_thresh=1e9)
    assert ours.w_ate[1] == pytest.approx(rot.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-5)


# --------------------------------------------------------------------------- kidnapped robot, coverage
def _kidnap_run(recover_at: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """20 frames at 1 s; the robot is carried from x = 0 to x = 10 at t = 10. The estimate converges
    at t = 2, stays at the old place after the kidnap (no pose for t = 10..12, wrong at 13) and is
    right again from ``recover_at`` on."""
    t = np.arange(20, dtype=np.float64)
    gt = np.zeros((20, 3))
    gt[10:, 0] = 10.0
    est = np.full((20, 3), np.nan)
    est[2:10] = 0.0
    est[13:] = 0.0
    est[t >= recover_at] = gt[t >= recover_at]
    return est, gt, t


def test_kidnap_metrics_by_hand() -> None:
    from vlmgloc.eval.metrics import KidnapMetrics, aggregate_kidnap, kidnap_metrics

    est, gt, t = _kidnap_run(14.0)
    m = kidnap_metrics(est, gt, t, kidnap_t=10.0)
    # after the kidnap: t = 10..19 (9 s); 80 % -> recovered by t = 17.2; first convergence t = 14
    assert m.localized_before and m.recovered and m.time_to_recover_s == pytest.approx(4.0)
    assert m.tracked_after  # converged from 14 to the end, 14 <= 10 + 0.95 * 9
    assert m.coverage_after == pytest.approx(0.7)  # 13..19 of 10..19 had a pose
    late = kidnap_metrics(*_kidnap_run(18.0), kidnap_t=10.0)
    assert not late.recovered and late.time_to_recover_s is None and late.tracked_after  # 18 > 17.2, 18 <= 18.55
    summary = aggregate_kidnap([m, late])
    assert (summary.recovered, summary.median_time_to_recover_s, summary.tracked_after) == (0.5, 4.0, 1.0)
    assert KidnapMetrics.from_dict(m.to_dict()) == m
    with pytest.raises(TrajectoryError, match="after the last frame"):
        kidnap_metrics(est, gt, t, kidnap_t=30.0)


def test_zero_time_span_cutoff_falls_back_to_frame_index() -> None:
    np.testing.assert_array_equal(within_cutoff(5, np.ones(5), 0.5), [True, True, True, False, False])


def test_coverage_is_the_share_of_frames_with_an_estimate_after_convergence() -> None:
    est, gt, t = _kidnap_run(14.0)
    m = trajectory_metrics(est, gt, t)
    # first convergence at frame 2; frames 10, 11, 12 of 2..19 have no pose: 15 / 18
    assert m.w_coverage == pytest.approx(15 / 18)
    assert aggregate([m]).coverage == pytest.approx(15 / 18)


# --------------------------------------------------------------------------- trust: held, false-confident, ellipse
def test_trust_metrics_by_hand() -> None:
    from vlmgloc.eval.metrics import mahalanobis_xy, trust_metrics

    t, est, gt, converged, cov = trust_run()
    d2 = mahalanobis_xy(est, gt, cov)
    np.testing.assert_allclose(d2[[1, 4, 5, 7, 9]], [900.0, 6.25, 1.0, 0.25, 4.0])
    assert np.isnan(d2[[0, 6, 8]]).all()  # no pose, no pose and no covariance, singular x-y block
    m = trust_metrics(t, est, gt, converged, cov)
    # right: 3, 4, 5, 8, 9; from the first right frame (3) on: frames 3..9 = 7, of which 5 right
    assert (m.first_right, m.held_right, m.held_frames) == (3, 5, 7)
    assert m.held_share == pytest.approx(5 / 7)
    # confident from frame 1 (before the first right): window 1..9 = 9 frames; wrong and confident: 1, 6, 7
    assert (m.first_confident, m.false_confident_frames, m.false_confident_window) == (1, 3, 9)
    assert m.false_confident_share == pytest.approx(1 / 3)
    # confident frames 1, 4, 5, 6, 7, 8, 9 = 7; inside their ellipse: 5, 7, 9; no usable ellipse: 6, 8
    assert (m.ellipse_covered, m.confident_frames, m.no_ellipse_frames) == (3, 7, 2)
    assert m.ellipse_coverage == pytest.approx(3 / 7)
    assert (m.time_to_right_s, m.time_to_confident_s, m.confident_minus_right_s) == (3.0, 1.0, -2.0)
    assert m.claim_wait_s is None  # the first confident frame (1) is wrong
    assert m.n_frames == 10


def test_trust_metrics_edge_cases() -> None:
    from vlmgloc.eval.metrics import trust_metrics

    t, est, gt, converged, cov = trust_run()
    never_right = trust_metrics(t, est + [5.0, 0.0, 0.0], gt, converged, cov)
    assert never_right.held_share is None and never_right.held_frames == 0 and never_right.first_right is None
    # every confident frame is wrong; the window starts at the first confident frame (1): 7 of 9
    assert never_right.false_confident_share == pytest.approx(7 / 9)
    assert never_right.time_to_right_s is None and never_right.confident_minus_right_s is None
    assert never_right.ellipse_coverage == 0.0  # 5 m outside every ellipse

    silent = trust_metrics(t, est, gt, np.zeros(10, dtype=bool), cov)  # right but never confident
    assert silent.held_share == pytest.approx(5 / 7)
    assert silent.false_confident_share == 0.0 and silent.false_confident_window == 7  # from frame 3
    assert silent.ellipse_coverage is None and silent.confident_frames == 0
    assert silent.time_to_confident_s is None and silent.confident_minus_right_s is None

    nothing = trust_metrics(t, np.full((10, 3), np.nan), gt, np.zeros(10, dtype=bool), np.full((10, 3, 3), np.nan))
    assert nothing.held_share is None and nothing.false_confident_share is None and nothing.ellipse_coverage is None
    assert nothing.false_confident_window == 0 and nothing.false_confident_frames == 0

    blind = trust_metrics(t, np.full((10, 3), np.nan), gt, np.ones(10, dtype=bool), np.full((10, 3, 3), np.nan))
    assert blind.false_confident_share == 1.0 and blind.ellipse_coverage == 0.0 and blind.no_ellipse_frames == 10

    late = converged.copy()
    late[:5] = False  # confident from frame 5, right from frame 3: the window still starts at 3
    m = trust_metrics(t, est, gt, late, cov)
    assert m.false_confident_window == 7 and m.false_confident_frames == 2  # frames 6 and 7
    assert m.confident_minus_right_s == 2.0
    assert m.claim_wait_s == 2.0  # right from 3 without a break: the whole wait was on a right pose

    touched = converged.copy()
    touched[:9] = False  # confident at 9 only: right at 3-5, wrong at 6-7 (no pose, heading), right again at 8
    m = trust_metrics(t, est, gt, touched, cov)
    assert m.confident_minus_right_s == 6.0  # from the touch at 3
    assert m.claim_wait_s == 1.0  # from 8, where the right stretch that ends in the claim began


def test_trust_metrics_bad_input_is_a_clear_error() -> None:
    from vlmgloc.eval.metrics import trust_metrics

    t, est, gt, converged, cov = trust_run()
    with pytest.raises(TrajectoryError, match="converged must be an"):
        trust_metrics(t, est, gt, converged[:9], cov)
    with pytest.raises(TrajectoryError, match="converged must be an"):
        trust_metrics(t, est, gt, converged.astype(float), cov)
    with pytest.raises(TrajectoryError, match=r"\(N, 3, 3\)"):
        trust_metrics(t, est, gt, converged, cov[:, :2, :2])
    with pytest.raises(TrajectoryError, match="non-decreasing"):
        trust_metrics(t[::-1], est, gt, converged, cov)


def test_trust_round_trip_and_aggregate_by_hand() -> None:
    from vlmgloc.eval.metrics import TrustMetrics, TrustSummary, aggregate_trust, trust_metrics

    t, est, gt, converged, cov = trust_run()
    a = trust_metrics(t, est, gt, converged, cov)
    assert TrustMetrics.from_dict(a.to_dict()) == a
    written_before = {k: v for k, v in a.to_dict().items() if k != "claim_wait_s"}
    assert TrustMetrics.from_dict(written_before).claim_wait_s is None
    # b: 4 frames 5 m off, all confident, unit covariance (25 > 5.991): never right
    t4 = np.arange(4, dtype=float)
    gt4 = np.zeros((4, 3))
    b = trust_metrics(t4, gt4 + [5.0, 0.0, 0.0], gt4, np.ones(4, dtype=bool), np.tile(np.eye(3), (4, 1, 1)))
    assert (b.held_share, b.false_confident_share, b.ellipse_coverage) == (None, 1.0, 0.0)
    s = aggregate_trust([a, b])
    assert s.held_share == pytest.approx(5 / 7) and s.held_share_pooled == pytest.approx(5 / 7)  # b has none
    assert s.false_confident_share == pytest.approx((1 / 3 + 1.0) / 2)
    assert s.false_confident_share_pooled == pytest.approx((3 + 4) / (9 + 4)) and s.false_confident_frames == 7
    assert s.ellipse_coverage == pytest.approx((3 / 7 + 0.0) / 2)
    assert s.ellipse_coverage_pooled == pytest.approx(3 / (7 + 4))
    assert (s.time_to_right_s, s.time_to_confident_s, s.confident_minus_right_s) == (3.0, 0.5, -2.0)
    assert s.runs == 2
    assert s.claim_wait_s is None  # neither run's first claim is right
    late = converged.copy()
    late[:5] = False
    assert aggregate_trust([a, b, trust_metrics(t, est, gt, late, cov)]).claim_wait_s == 2.0
    assert TrustSummary.from_dict(s.to_dict()) == s
    old = TrustSummary.from_dict({"held_share": 0.9, "runs": 3})  # a file written before the other keys
    assert old.held_share == 0.9 and old.false_confident_share is None and old.false_confident_frames == 0
    summary = aggregate([trajectory_metrics(est, gt, t)])
    assert summary.trust is None and summary.to_dict()["trust"] is None
