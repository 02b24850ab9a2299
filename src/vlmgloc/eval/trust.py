"""Trust metrics of a run from what it wrote: ``OUT.states.jsonl`` (and ``OUT.tum``) against ground truth.

The file side of :func:`vlmgloc.eval.metrics.trust_metrics` (held share, false-confident share, 95 %
ellipse coverage, time to confident vs time to right). The states file is the run's frame list: each
frame's time, state, pose and covariance; ground truth is matched to those times by SE(2)
interpolation. Any tool that writes a states file (``vlmgloc localize``, ``localize-bag``, the ROS
node, a benchmark) is measured the same way.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from vlmgloc.data.rosbag.sync import interpolate_poses, nearest_within
from vlmgloc.data.states import FrameState, StateTrack, read_states, states_path
from vlmgloc.data.tum import Trajectory, read_tum
from vlmgloc.errors import TrajectoryError
from vlmgloc.eval.metrics import TrustMetrics, trust_metrics
from vlmgloc.geometry import angle_diff

if TYPE_CHECKING:
    from vlmgloc.filter.types import Estimate

__all__ = ["track_trust_metrics", "trust_metrics_of_files", "trust_of_estimates", "trust_of_run"]

log = logging.getLogger(__name__)

_SAME_TIME_S = 1e-6
_SAME_POSE = 1e-4
"""TUM files keep 6 decimals of x, y: an estimate row equals its states pose to this (m, rad)."""


def track_trust_metrics(
    track: StateTrack,
    gt: Trajectory,
    tolerance_s: float = 0.05,
    max_gap_s: float = 1.0,
    source: str | Path | None = None,
) -> TrustMetrics:
    """Trust metrics of a states track against ground truth interpolated at its frame times.

    A frame at a ground-truth time takes that pose. Frames outside the ground truth (more than
    ``tolerance_s`` beyond its ends, or inside a gap longer than ``max_gap_s``) are left out with a logged note; none left is a :class:`TrajectoryError`
    naming ``source``.
    """
    if len(track.t) == 0:
        raise TrajectoryError("the states file has no frames", path=source)
    gt_at, valid = interpolate_poses(gt.t, gt.poses, track.t, tolerance_s, max_gap_s)
    exact = nearest_within(gt.t, track.t, _SAME_TIME_S)  # a frame at a ground-truth time takes that pose
    gt_at[exact >= 0] = gt.poses[exact[exact >= 0]]
    valid |= exact >= 0
    if not valid.any():
        raise TrajectoryError(
            f"no frame lies within the ground truth (states t = {track.t[0]:.3f}..{track.t[-1]:.3f} s, "
            f"ground truth t = {_span(gt)})",
            path=source,
        )
    if not valid.all():
        log.warning(
            "%s: %d of %d frames have no ground truth nearby; trust metrics use the other %d",
            source or "states",
            int(np.sum(~valid)),
            len(valid),
            int(np.sum(valid)),
        )
    return trust_metrics(
        track.t[valid], track.poses[valid], gt_at[valid], track.converged[valid], track.covariances[valid]
    )


def _span(trajectory: Trajectory) -> str:
    return "none" if len(trajectory) == 0 else f"{trajectory.t[0]:.3f}..{trajectory.t[-1]:.3f} s"


def _check_estimate(track: StateTrack, estimate: Trajectory, estimate_path: Path, states: Path) -> None:
    """The estimate file must hold exactly the states file's frames with a pose (the same run)."""
    posed = np.flatnonzero(np.all(np.isfinite(track.poses), axis=1))
    index = nearest_within(track.t[posed], estimate.t, _SAME_TIME_S)
    unmatched = np.flatnonzero(index < 0)
    if len(unmatched):
        raise TrajectoryError(
            f"estimate pose at t = {estimate.t[unmatched[0]]:.6f} has no frame with a pose in {states}",
            path=estimate_path,
        )
    claimed = track.poses[posed[index]]
    off = np.maximum(
        np.abs(claimed[:, :2] - estimate.poses[:, :2]).max(axis=1, initial=0.0),
        np.abs(angle_diff(claimed[:, 2], estimate.poses[:, 2])),
    )
    differs = np.flatnonzero(off > _SAME_POSE)
    if len(differs):
        row = differs[0]
        raise TrajectoryError(
            f"estimate pose at t = {estimate.t[row]:.6f} differs from {states} "
            f"({estimate.poses[row].tolist()} vs {claimed[row].tolist()}): not the same run",
            path=estimate_path,
        )
    if len(estimate) != len(posed):
        raise TrajectoryError(
            f"{len(estimate)} estimate poses but {len(posed)} frames with a pose in {states}: not the same run",
            path=estimate_path,
        )


def trust_metrics_of_files(
    estimate_tum: str | Path | None,
    states_jsonl: str | Path | None,
    gt: Trajectory | str | Path,
    tolerance_s: float = 0.05,
    max_gap_s: float = 1.0,
) -> TrustMetrics:
    """Trust metrics of one run from its files (no CLI, for benchmarks and tools).

    Args:
        estimate_tum: the run's ``OUT.tum``, checked to hold exactly the states file's posed frames;
            None to skip the check.
        states_jsonl: its ``OUT.states.jsonl`` (None: the one beside ``estimate_tum``).
        gt: ground truth, a TUM file or a :class:`~vlmgloc.data.tum.Trajectory`.
        tolerance_s, max_gap_s: how far ground truth may be from a frame (see :func:`track_trust_metrics`).
    """
    if states_jsonl is None:
        if estimate_tum is None:
            raise TrajectoryError("trust metrics need a states file or an estimate with one beside it")
        states_jsonl = states_path(estimate_tum)
    states = Path(states_jsonl)
    if not states.is_file():
        raise TrajectoryError("states file not found", path=states)
    track = StateTrack.from_states(read_states(states))
    if estimate_tum is not None:
        _check_estimate(track, read_tum(estimate_tum), Path(estimate_tum), states)
    truth = gt if isinstance(gt, Trajectory) else read_tum(gt)
    return track_trust_metrics(track, truth, tolerance_s, max_gap_s, source=states)


def trust_of_estimates(t: ArrayLike, gt: ArrayLike, per_frame: Sequence[Estimate]) -> TrustMetrics:
    """Trust metrics from a run's per-frame filter answers (``Estimate.converged``, ``.covariance``)."""
    times = np.asarray(t, dtype=np.float64).reshape(-1)
    states = [
        FrameState(float(ti), "converged" if e.converged else "searching", e.pose, e.covariance)
        for ti, e in zip(times, per_frame, strict=True)
    ]
    track = StateTrack.from_states(states)
    return trust_metrics(track.t, track.poses, gt, track.converged, track.covariances)


def trust_of_run(
    estimate: Path, t: ArrayLike, gt: ArrayLike, per_frame: Sequence[Estimate] | None = None
) -> TrustMetrics | None:
    """An evaluation run's trust metrics: from the states file beside ``estimate`` when it exists (what
    the localizer published), else from ``per_frame``; None with neither."""
    if states_path(estimate).is_file():
        truth = Trajectory(t, gt)
        return trust_metrics_of_files(estimate if estimate.is_file() else None, None, truth, max_gap_s=math.inf)
    if per_frame is not None:
        return trust_of_estimates(t, gt, per_frame)
    return None
