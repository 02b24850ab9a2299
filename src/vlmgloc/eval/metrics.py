"""The paper's evaluation metrics (Section 5, Appendix E), pure numpy over whole trajectories.

A trajectory is evaluated frame by frame against ground truth in the map frame, with no alignment:
a localizer must be right in the map, not up to a rigid transform. Estimates are ``(N, 3)`` arrays
with a NaN row wherever the localizer gave no pose; such frames are never converged.

Choices the paper leaves open (also in ``docs/evaluation.md``):

* The 95 % cutoff is measured in time since the first frame (``t_i - t_0 <= 0.95 (t_end - t_0)``),
  which is robust to varying frame rates; without timestamps, or when they span no time at all, the
  frame index is used instead.
* G-error, W-ATE and time-to-converge are defined only for globally successful runs, T-ATE only for
  tracking-successful runs (a run whose first convergence comes after the cutoff has no G-error).
* W-ATE skips frames without an estimate after the first convergence (an error cannot be computed for
  them); the share that had one is reported beside it as ``w_coverage`` (a localizer cannot look good
  by withholding its pose). For tracking such frames are failures.
* Kidnapped robot (a ``kidnap`` event in the dataset): *recovered* when the estimate converges again
  within the first 80 % of the time left after the kidnap; *time to recover* from the kidnap to that
  convergence; *tracked after* when the run's final converged stretch starts after the kidnap and
  within the 95 % cutoff of the time after it.
* Rotation RMSE is the RMS of the wrapped heading error.

Trust metrics (:func:`trust_metrics`): whether what the localizer *claims* (its state and covariance,
``OUT.states.jsonl``) can be acted on. A frame is *right* when :func:`convergence_mask` holds (within
0.7 m and pi/4, strict; no pose is not right), *confident* when its state is ``converged``.

* **Held share**: among the frames from the first right frame to the end, the share that are right.
  Defined when the run has a right frame.
* **False-confident share**: among the frames from the first confident or first right frame
  (whichever is earlier) to the end, the share that are confident but not right (error >= 0.7 m or
  >= pi/4, or no pose); the count of such frames is kept beside it. Defined when the run has a
  confident or a right frame.
* **95 % ellipse coverage**: among the confident frames, the share whose x-y error lies inside their
  own 95 % ellipse: ``e^T S^-1 e < chi2_2(0.95) = -2 ln 0.05 = 5.991`` with ``e`` the x-y error and
  ``S`` the covariance's x-y block. A confident frame without a pose, without a covariance or with a
  singular (not positive definite) x-y block is not covered. Defined when the run has a confident frame.
* **Time to right / time to confident**: seconds from the first frame to the first right / first
  confident frame; **confident - right** is their difference (negative: confident before right).
* Over runs (:func:`aggregate_trust`): the mean of each per-run value over the runs where it is
  defined, and the *pooled* share (all runs' frames together) beside it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, SupportsFloat

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import TrajectoryError
from vlmgloc.geometry import ELLIPSE_CHI2_95, angle_diff

__all__ = [
    "TRANSLATION_THRESHOLD_M",
    "ROTATION_THRESHOLD_RAD",
    "CUTOFF_FRACTION",
    "SWEEP_THRESHOLDS_M",
    "pose_errors",
    "convergence_mask",
    "within_cutoff",
    "rmse",
    "translation_ate",
    "TrajectoryMetrics",
    "trajectory_metrics",
    "KIDNAP_RECOVERY_FRACTION",
    "KidnapMetrics",
    "kidnap_metrics",
    "KidnapSummary",
    "aggregate_kidnap",
    "threshold_sweep",
    "MethodSummary",
    "aggregate",
    "aggregate_sweep",
    "success_curve",
    "ELLIPSE_CHI2_95",
    "mahalanobis_xy",
    "TrustMetrics",
    "trust_metrics",
    "TrustSummary",
    "aggregate_trust",
]

TRANSLATION_THRESHOLD_M = 0.7
ROTATION_THRESHOLD_RAD = math.pi / 4.0
CUTOFF_FRACTION = 0.95
SWEEP_THRESHOLDS_M = (0.7, 0.8, 0.9)
KIDNAP_RECOVERY_FRACTION = 0.8

FloatArray = NDArray[np.float64]


def _poses(values: ArrayLike, name: str) -> FloatArray:
    poses = np.asarray(values, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise TrajectoryError(f"{name} must be an (N, 3) array of [x, y, theta], got shape {poses.shape}")
    return poses


def _check_inputs(
    est: ArrayLike, gt: ArrayLike, t: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    est_a = _poses(est, "estimate")
    gt_a = _poses(gt, "ground truth")
    if len(est_a) != len(gt_a):
        raise TrajectoryError(f"{len(est_a)} estimates but {len(gt_a)} ground-truth poses")
    if not np.all(np.isfinite(gt_a)):
        raise TrajectoryError("ground truth has NaN or infinite poses")
    t_a = None
    if t is not None:
        t_a = np.asarray(t, dtype=np.float64).reshape(-1)
        if len(t_a) != len(gt_a):
            raise TrajectoryError(f"{len(t_a)} timestamps but {len(gt_a)} poses")
        if not np.all(np.isfinite(t_a)) or np.any(np.diff(t_a) < 0):
            raise TrajectoryError("timestamps must be finite and non-decreasing")
    return est_a, gt_a, t_a


def pose_errors(est: ArrayLike, gt: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Per-frame translation error (m) and absolute wrapped heading error (rad); NaN where no estimate."""
    est_a, gt_a, _ = _check_inputs(est, gt, None)
    missing = ~np.all(np.isfinite(est_a), axis=1)
    trans = np.hypot(est_a[:, 0] - gt_a[:, 0], est_a[:, 1] - gt_a[:, 1])
    with np.errstate(invalid="ignore"):
        rot = np.abs(angle_diff(est_a[:, 2], gt_a[:, 2]))
    trans[missing] = np.nan
    rot[missing] = np.nan
    return trans, rot


def convergence_mask(
    est: ArrayLike,
    gt: ArrayLike,
    t_thresh: float = TRANSLATION_THRESHOLD_M,
    r_thresh: float = ROTATION_THRESHOLD_RAD,
) -> NDArray[np.bool_]:
    """Frames where the estimate is within ``t_thresh`` metres and ``r_thresh`` radians (both strict).

    ``r_thresh = inf`` gives the translation-only criterion of Appendix E. No estimate -> False.
    """
    trans, rot = pose_errors(est, gt)
    with np.errstate(invalid="ignore"):
        return (trans < t_thresh) & (rot < r_thresh)


def within_cutoff(n: int, t: ArrayLike | None = None, fraction: float = CUTOFF_FRACTION) -> NDArray[np.bool_]:
    """Frames inside the first ``fraction`` of the trajectory: by time if ``t`` is given, else by index."""
    if n == 0:
        return np.zeros(0, dtype=bool)
    t_a = None if t is None else np.asarray(t, dtype=np.float64).reshape(-1)
    if t_a is None or not t_a[-1] - t_a[0] > 0:
        progress = np.arange(n, dtype=np.float64) / max(n - 1, 1)
    else:
        progress = (t_a - t_a[0]) / (t_a[-1] - t_a[0])
    return progress <= fraction + 1e-12


def rmse(values: ArrayLike) -> float:
    """Root mean square of the finite values (NaN when there are none)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if len(v) else float("nan")


def translation_ate(est: ArrayLike, gt: ArrayLike) -> float:
    """Translation RMSE over every frame with an estimate (evo's APE, translation part, no alignment)."""
    trans, _ = pose_errors(est, gt)
    return rmse(trans)


def _pair(a: SupportsFloat, b: SupportsFloat) -> tuple[float, float] | None:
    x, y = float(a), float(b)
    return None if not (math.isfinite(x) and math.isfinite(y)) else (x, y)


@dataclass(frozen=True)
class TrajectoryMetrics:
    """Every Section 5 metric of one run; errors are ``(translation m, rotation rad)`` or None.

    Attributes:
        global_success: the first convergence lies within the first 95 % of the trajectory.
        first_converged: frame index of the first convergence (None if never).
        time_to_converge_s: seconds from the first frame to that convergence (successful runs only).
        g_error: errors at the first convergence (successful runs only).
        w_ate: RMSE from the first convergence to the end, over frames with an estimate.
        w_coverage: share of frames from the first convergence on that had an estimate.
        tracking_success: the converged final stretch starts within the cutoff.
        tracking_start: frame index where that final stretch starts (None if the last frame is not converged).
        t_ate: RMSE over the final stretch (tracking-successful runs only).
        ate_tracking_success: globally successful and W-ATE translation below the threshold (the paper's
            lenient "ATE threshold" tracking, Section 6).
        n_frames, n_estimated, duration_s: trajectory size, frames with a pose, time span.
    """

    global_success: bool
    first_converged: int | None
    time_to_converge_s: float | None
    g_error: tuple[float, float] | None
    w_ate: tuple[float, float] | None
    w_coverage: float | None
    tracking_success: bool
    tracking_start: int | None
    t_ate: tuple[float, float] | None
    ate_tracking_success: bool
    n_frames: int
    n_estimated: int
    duration_s: float

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        for key in ("g_error", "w_ate", "t_ate"):
            if data[key] is not None:
                data[key] = list(data[key])
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrajectoryMetrics:
        values = dict(data)
        for key in ("g_error", "w_ate", "t_ate"):
            if values.get(key) is not None:
                values[key] = tuple(float(v) for v in values[key])
        return cls(**values)


def trajectory_metrics(
    est: ArrayLike,
    gt: ArrayLike,
    t: ArrayLike | None = None,
    t_thresh: float = TRANSLATION_THRESHOLD_M,
    r_thresh: float = ROTATION_THRESHOLD_RAD,
    cutoff: float = CUTOFF_FRACTION,
) -> TrajectoryMetrics:
    """The paper's metrics for one run (estimate rows NaN where the localizer gave no pose)."""
    est_a, gt_a, t_a = _check_inputs(est, gt, t)
    n = len(gt_a)
    times = t_a if t_a is not None else np.arange(n, dtype=np.float64)
    trans, rot = pose_errors(est_a, gt_a)
    with np.errstate(invalid="ignore"):
        converged = (trans < t_thresh) & (rot < r_thresh)
    inside = within_cutoff(n, t_a, cutoff)
    n_estimated = int(np.sum(np.isfinite(trans)))
    duration = float(times[-1] - times[0]) if n else 0.0

    hits = np.flatnonzero(converged)
    first = int(hits[0]) if len(hits) else None
    global_success = first is not None and bool(inside[first])
    g_error = w_ate = None
    w_coverage = time_to_converge = None
    if global_success:
        g_error = _pair(trans[first], rot[first])
        w_ate = _pair(rmse(trans[first:]), rmse(rot[first:]))
        w_coverage = float(np.mean(np.isfinite(trans[first:])))
        time_to_converge = float(times[first] - times[0])

    not_converged = np.flatnonzero(~converged)
    if n == 0 or (len(not_converged) and not_converged[-1] == n - 1):
        start = None
    else:
        start = int(not_converged[-1] + 1) if len(not_converged) else 0
    tracking_success = start is not None and bool(inside[start])
    t_ate = _pair(rmse(trans[start:]), rmse(rot[start:])) if tracking_success else None
    ate_tracking = bool(global_success and w_ate is not None and w_ate[0] < t_thresh)
    return TrajectoryMetrics(
        global_success=bool(global_success),
        first_converged=first,
        time_to_converge_s=time_to_converge,
        g_error=g_error,
        w_ate=w_ate,
        w_coverage=w_coverage,
        tracking_success=bool(tracking_success),
        tracking_start=start,
        t_ate=t_ate,
        ate_tracking_success=ate_tracking,
        n_frames=n,
        n_estimated=n_estimated,
        duration_s=duration,
    )


@dataclass(frozen=True)
class KidnapMetrics:
    """How one run handled a kidnap at ``kidnap_t`` (see the module notes for the definitions).

    Attributes:
        localized_before: the estimate had converged at some frame before the kidnap.
        recovered: converged again within the first 80 % of the time left after the kidnap.
        time_to_recover_s: kidnap to first convergence after it (recovered runs only).
        tracked_after: the final converged stretch starts after the kidnap, within its 95 % cutoff.
        coverage_after: share of frames after the kidnap with an estimate.
    """

    kidnap_t: float
    localized_before: bool
    recovered: bool
    time_to_recover_s: float | None
    tracked_after: bool
    coverage_after: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> KidnapMetrics:
        return cls(**data)


def kidnap_metrics(
    est: ArrayLike,
    gt: ArrayLike,
    t: ArrayLike,
    kidnap_t: float,
    t_thresh: float = TRANSLATION_THRESHOLD_M,
    r_thresh: float = ROTATION_THRESHOLD_RAD,
    recovery_fraction: float = KIDNAP_RECOVERY_FRACTION,
    cutoff: float = CUTOFF_FRACTION,
) -> KidnapMetrics:
    """Recovery from a kidnap at time ``kidnap_t`` (frames at or after it are the robot's new place)."""
    est_a, gt_a, t_a = _check_inputs(est, gt, t)
    assert t_a is not None
    after = t_a >= kidnap_t
    if not after.any():
        raise TrajectoryError(f"the kidnap at t = {kidnap_t} lies after the last frame (t = {t_a[-1]})")
    converged = convergence_mask(est_a, gt_a, t_thresh, r_thresh)
    k = int(np.argmax(after))
    post = trajectory_metrics(est_a[k:], gt_a[k:], t_a[k:], t_thresh, r_thresh, cutoff)
    recovered_within = within_cutoff(len(t_a) - k, t_a[k:], recovery_fraction)
    first = post.first_converged
    recovered = first is not None and bool(recovered_within[first])
    return KidnapMetrics(
        kidnap_t=float(kidnap_t),
        localized_before=bool(converged[:k].any()),
        recovered=recovered,
        time_to_recover_s=float(t_a[k + first] - kidnap_t) if recovered and first is not None else None,
        tracked_after=post.tracking_success,
        coverage_after=float(post.n_estimated / post.n_frames) if post.n_frames else 0.0,
    )


@dataclass
class KidnapSummary:
    """Kidnap results over runs: rates over all runs, the median time over the recovered ones."""

    recovered: float | None
    median_time_to_recover_s: float | None
    tracked_after: float | None
    localized_before: float | None
    coverage_after: float | None
    runs: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def aggregate_kidnap(runs: Sequence[KidnapMetrics]) -> KidnapSummary:
    if not runs:
        return KidnapSummary(None, None, None, None, None, 0)
    times = [r.time_to_recover_s for r in runs if r.time_to_recover_s is not None]
    return KidnapSummary(
        recovered=float(np.mean([r.recovered for r in runs])),
        median_time_to_recover_s=float(np.median(times)) if times else None,
        tracked_after=float(np.mean([r.tracked_after for r in runs])),
        localized_before=float(np.mean([r.localized_before for r in runs])),
        coverage_after=float(np.mean([r.coverage_after for r in runs])),
        runs=len(runs),
    )


def threshold_sweep(
    est: ArrayLike,
    gt: ArrayLike,
    t: ArrayLike | None = None,
    thresholds_m: Sequence[float] = SWEEP_THRESHOLDS_M,
    r_thresh: float = ROTATION_THRESHOLD_RAD,
    cutoff: float = CUTOFF_FRACTION,
) -> dict[str, dict[str, dict[str, bool]]]:
    """Appendix E: global and tracking success at each translation threshold, translation-only and joint.

    Returns ``{"translation_only" | "joint": {"0.7": {"global": bool, "tracking": bool}, ...}}``.
    """
    result: dict[str, dict[str, dict[str, bool]]] = {}
    for mode, rot in (("translation_only", math.inf), ("joint", r_thresh)):
        result[mode] = {}
        for threshold in thresholds_m:
            m = trajectory_metrics(est, gt, t, t_thresh=threshold, r_thresh=rot, cutoff=cutoff)
            result[mode][f"{threshold:g}"] = {"global": m.global_success, "tracking": m.tracking_success}
    return result


# --------------------------------------------------------------------------------------------- trust
def mahalanobis_xy(est: ArrayLike, gt: ArrayLike, covariances: ArrayLike) -> FloatArray:
    """Squared Mahalanobis distance of each frame's x-y error under its covariance's x-y block.

    NaN where the frame has no pose or no covariance, or its x-y block is not positive definite.
    """
    est_a, gt_a, _ = _check_inputs(est, gt, None)
    cov = np.asarray(covariances, dtype=np.float64)
    if cov.shape != (len(est_a), 3, 3):
        raise TrajectoryError(f"covariances must be an (N, 3, 3) array with N = {len(est_a)}, got shape {cov.shape}")
    dx = est_a[:, 0] - gt_a[:, 0]
    dy = est_a[:, 1] - gt_a[:, 1]
    a, b, c = cov[:, 0, 0], 0.5 * (cov[:, 0, 1] + cov[:, 1, 0]), cov[:, 1, 1]
    with np.errstate(invalid="ignore"):
        det = a * c - b * b
        usable = np.isfinite(dx) & np.isfinite(dy) & np.isfinite(det) & (a > 0) & (det > 0)
    safe_det = np.where(usable, det, 1.0)
    d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / safe_det
    return np.where(usable, d2, np.nan)


def _first(mask: NDArray[np.bool_]) -> int | None:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if len(hits) else None


def _share(numerator: int, denominator: int) -> float | None:
    return numerator / denominator if denominator > 0 else None


@dataclass(frozen=True)
class TrustMetrics:
    """How far one run's claims (state, covariance) can be trusted; see the module notes.

    Attributes:
        held_share: right frames / frames from the first right frame on (None if never right).
        held_right, held_frames: that share's numerator and denominator.
        false_confident_share: confident-but-not-right frames / frames from the first confident or
            first right frame on (None if neither exists).
        false_confident_frames, false_confident_window: that share's numerator and denominator.
        ellipse_coverage: confident frames whose x-y error is inside their 95 % ellipse / confident
            frames (None if never confident).
        ellipse_covered, confident_frames: that share's numerator and denominator.
        no_ellipse_frames: confident frames without a pose or a usable (positive definite) covariance.
        first_right, first_confident: frame indices (None if never).
        time_to_right_s, time_to_confident_s: seconds from the first frame to those frames.
        confident_minus_right_s: ``time_to_confident_s - time_to_right_s`` (None unless both exist).
        n_frames: frames in the run.
        claim_wait_s: seconds from the start of the unbroken right stretch that runs into the first
            confident frame to that frame: how long the claim waited on a pose that stayed right (None
            when the first confident frame is not right, or there is none). Below
            ``confident_minus_right_s`` when the search touched the right pose and left it first.
    """

    held_share: float | None
    held_right: int
    held_frames: int
    false_confident_share: float | None
    false_confident_frames: int
    false_confident_window: int
    ellipse_coverage: float | None
    ellipse_covered: int
    confident_frames: int
    no_ellipse_frames: int
    first_right: int | None
    first_confident: int | None
    time_to_right_s: float | None
    time_to_confident_s: float | None
    confident_minus_right_s: float | None
    n_frames: int
    claim_wait_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrustMetrics:
        """``claim_wait_s`` may be missing (a results file written before it existed)."""
        return cls(**data)


def trust_metrics(
    t: ArrayLike,
    est: ArrayLike,
    gt: ArrayLike,
    converged: ArrayLike,
    covariances: ArrayLike,
    t_thresh: float = TRANSLATION_THRESHOLD_M,
    r_thresh: float = ROTATION_THRESHOLD_RAD,
) -> TrustMetrics:
    """Trust metrics of one run: times ``t`` (N,), estimate (N, 3) with NaN rows, ground truth (N, 3),
    the converged flags (N,) and the claimed covariances (N, 3, 3), NaN where a frame had none."""
    est_a, gt_a, t_a = _check_inputs(est, gt, t)
    assert t_a is not None
    n = len(gt_a)
    confident = np.asarray(converged)
    if confident.shape != (n,) or confident.dtype != np.bool_:
        raise TrajectoryError(
            f"converged must be an (N,) bool array with N = {n}, got {confident.dtype} {confident.shape}"
        )
    right = convergence_mask(est_a, gt_a, t_thresh, r_thresh)
    d2 = mahalanobis_xy(est_a, gt_a, covariances)

    first_right = _first(right)
    first_confident = _first(confident)
    held_right = held_frames = 0
    if first_right is not None:
        held_right, held_frames = int(np.sum(right[first_right:])), n - first_right
    starts = [i for i in (first_right, first_confident) if i is not None]
    window = n - min(starts) if starts else 0
    false_confident = int(np.sum(confident & ~right))
    with np.errstate(invalid="ignore"):
        covered = int(np.sum(confident & (d2 < ELLIPSE_CHI2_95)))
    n_confident = int(np.sum(confident))

    def since_start(index: int | None) -> float | None:
        return None if index is None else float(t_a[index] - t_a[0])

    time_right, time_confident = since_start(first_right), since_start(first_confident)
    claim_wait = None
    if first_confident is not None and right[first_confident]:
        wrong_before = np.flatnonzero(~right[:first_confident])
        stretch_start = int(wrong_before[-1]) + 1 if len(wrong_before) else 0
        claim_wait = float(t_a[first_confident] - t_a[stretch_start])
    return TrustMetrics(
        held_share=_share(held_right, held_frames),
        held_right=held_right,
        held_frames=held_frames,
        false_confident_share=_share(false_confident, window),
        false_confident_frames=false_confident,
        false_confident_window=window,
        ellipse_coverage=_share(covered, n_confident),
        ellipse_covered=covered,
        confident_frames=n_confident,
        no_ellipse_frames=int(np.sum(confident & np.isnan(d2))),
        first_right=first_right,
        first_confident=first_confident,
        time_to_right_s=time_right,
        time_to_confident_s=time_confident,
        confident_minus_right_s=(None if time_right is None or time_confident is None else time_confident - time_right),
        n_frames=n,
        claim_wait_s=claim_wait,
    )


@dataclass(frozen=True)
class TrustSummary:
    """Trust metrics over runs: per-run means over the runs where each is defined, pooled frame shares.

    Attributes:
        held_share, false_confident_share, ellipse_coverage: means of the per-run shares.
        held_share_pooled, false_confident_share_pooled, ellipse_coverage_pooled: the same shares over
            all runs' frames together.
        false_confident_frames: confident-but-not-right frames, summed over the runs.
        time_to_right_s, time_to_confident_s, confident_minus_right_s, claim_wait_s: means over the runs
            where defined.
        runs: runs with trust data.
    """

    held_share: float | None
    held_share_pooled: float | None
    false_confident_share: float | None
    false_confident_share_pooled: float | None
    false_confident_frames: int
    ellipse_coverage: float | None
    ellipse_coverage_pooled: float | None
    time_to_right_s: float | None
    time_to_confident_s: float | None
    confident_minus_right_s: float | None
    runs: int
    claim_wait_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrustSummary:
        """Missing keys (a results file written before a field existed) read as None / 0."""
        values: dict[str, Any] = {f: data.get(f) for f in cls.__dataclass_fields__}
        values["false_confident_frames"] = int(values["false_confident_frames"] or 0)
        values["runs"] = int(values["runs"] or 0)
        return cls(**values)


def _mean(values: Iterable[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(np.mean(kept)) if kept else None


def aggregate_trust(runs: Sequence[TrustMetrics]) -> TrustSummary:
    """Means of the per-run trust metrics (over the runs where each is defined) and pooled shares."""
    return TrustSummary(
        held_share=_mean(r.held_share for r in runs),
        held_share_pooled=_share(sum(r.held_right for r in runs), sum(r.held_frames for r in runs)),
        false_confident_share=_mean(r.false_confident_share for r in runs),
        false_confident_share_pooled=_share(
            sum(r.false_confident_frames for r in runs), sum(r.false_confident_window for r in runs)
        ),
        false_confident_frames=sum(r.false_confident_frames for r in runs),
        ellipse_coverage=_mean(r.ellipse_coverage for r in runs),
        ellipse_coverage_pooled=_share(sum(r.ellipse_covered for r in runs), sum(r.confident_frames for r in runs)),
        time_to_right_s=_mean(r.time_to_right_s for r in runs),
        time_to_confident_s=_mean(r.time_to_confident_s for r in runs),
        confident_minus_right_s=_mean(r.confident_minus_right_s for r in runs),
        runs=len(runs),
        claim_wait_s=_mean(r.claim_wait_s for r in runs),
    )


def _mean_pair(pairs: Iterable[tuple[float, float] | None]) -> list[float] | None:
    kept = [p for p in pairs if p is not None]
    if not kept:
        return None
    arr = np.asarray(kept, dtype=np.float64)
    return [float(v) for v in arr.mean(axis=0)]


@dataclass
class MethodSummary:
    """Means over runs: success rates over all runs, errors over the runs where they are defined.

    ``coverage`` is the mean ``w_coverage`` of the globally successful runs: the share of frames after
    the first convergence that had an estimate, i.e. the frames W-ATE is computed over. ``trust`` is
    the :class:`TrustSummary` of the runs that recorded their states (None when none did).
    """

    global_success: float | None
    g_error: list[float] | None
    w_ate: list[float] | None
    tracking_success: float | None
    t_ate: list[float] | None
    ate_tracking_success: float | None
    time_to_converge_s: float | None
    runs: int
    coverage: float | None = None
    trust: TrustSummary | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        extra = data.pop("extra")
        data.update(extra)
        return data


def aggregate(runs: Sequence[TrajectoryMetrics]) -> MethodSummary:
    """Mean success over all runs; mean of G-error/W-ATE over globally successful runs, T-ATE over
    tracking-successful runs; None where no run qualifies (or there are no runs)."""
    if not runs:
        return MethodSummary(None, None, None, None, None, None, None, 0)
    ttc = [r.time_to_converge_s for r in runs if r.time_to_converge_s is not None]
    coverage = [r.w_coverage for r in runs if r.w_coverage is not None]
    return MethodSummary(
        global_success=float(np.mean([r.global_success for r in runs])),
        g_error=_mean_pair(r.g_error for r in runs),
        w_ate=_mean_pair(r.w_ate for r in runs),
        tracking_success=float(np.mean([r.tracking_success for r in runs])),
        t_ate=_mean_pair(r.t_ate for r in runs),
        ate_tracking_success=float(np.mean([r.ate_tracking_success for r in runs])),
        time_to_converge_s=float(np.mean(ttc)) if ttc else None,
        runs=len(runs),
        coverage=float(np.mean(coverage)) if coverage else None,
    )


def aggregate_sweep(sweeps: Sequence[dict[str, dict[str, dict[str, bool]]]]) -> dict[str, dict[str, dict[str, float]]]:
    """Mean success per sweep cell over runs (same layout as :func:`threshold_sweep`, floats 0..1)."""
    if not sweeps:
        return {}
    out: dict[str, dict[str, dict[str, float]]] = {}
    for mode, cells in sweeps[0].items():
        out[mode] = {}
        for threshold, keys in cells.items():
            out[mode][threshold] = {key: float(np.mean([s[mode][threshold][key] for s in sweeps])) for key in keys}
    return out


def success_curve(
    times_to_converge: Sequence[float | None], horizon_s: float, n_points: int = 200
) -> tuple[FloatArray, FloatArray]:
    """Share of runs whose first (successful) convergence happened by each time since start.

    ``None`` entries are runs that never succeeded; they keep the curve below 1.
    """
    grid = np.linspace(0.0, max(horizon_s, 1e-9), n_points)
    if not times_to_converge:
        return grid, np.zeros(n_points)
    ttc = np.asarray([np.inf if v is None else v for v in times_to_converge], dtype=np.float64)
    share = np.mean(ttc[None, :] <= grid[:, None], axis=1)
    return grid, share
