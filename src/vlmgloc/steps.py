"""What one localization step looked like, handed to observers (live view, recorders) as it happens.

A :class:`StepRecord` is plain data: the estimate, the particle cloud, the scan, the ground truth,
the scene text and the camera image of one step. Whatever drives the live core (``replay_frames`` on
a dataset's frames, a ROS node) builds one per step with :func:`step_record` and passes it
to every :class:`StepObserver`; the Foxglove publisher and the particle recorder of ``vlmgloc.viz``
are such observers. This module imports only numpy so any layer can use it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "StepRecord",
    "StepObserver",
    "ObserverGroup",
    "step_record",
    "scan_points_in_robot_frame",
    "vlm_latency_of",
]


@dataclass(frozen=True)
class StepRecord:
    """One localization step, as observers see it.

    Attributes:
        index: step number since the start (0-based).
        t: data time of the step (seconds).
        pose: (3,) estimate ``[x, y, theta]``, or None while the filter has no mode.
        covariance: (3, 3) covariance of ``pose`` (x, y, theta) from the mode's particles, or None.
        converged: the filter's converged flag.
        spread_m: spread of the mode (m; inf without a mode).
        particles: (N, 3) particle poses after the step, or None when the localizer has none to show.
        weights: (N,) normalized particle weights, or None.
        scan_points: (B, 2) scan end points in the robot frame (no-returns dropped), or None.
        gt: (3,) ground-truth pose where known, else None.
        scene_text: the scene string applied at this step ("" for an empty scene), None when no
            semantic observation came in.
        vlm_latency_s: seconds the VLM took for that description, where known.
        image: the camera image of the step: a file path or encoded bytes (JPEG/PNG), or None.
        image_format: "jpeg" or "png" for ``image`` bytes (paths: taken from the suffix).
    """

    index: int
    t: float
    pose: NDArray[np.float64] | None = None
    covariance: NDArray[np.float64] | None = None
    converged: bool = False
    spread_m: float = math.inf
    particles: NDArray[np.float64] | None = None
    weights: NDArray[np.float64] | None = None
    scan_points: NDArray[np.float64] | None = None
    gt: NDArray[np.float64] | None = None
    scene_text: str | None = None
    vlm_latency_s: float | None = None
    image: Path | bytes | None = None
    image_format: str | None = None


@runtime_checkable
class StepObserver(Protocol):
    """Something that watches a run step by step (``close`` flushes files and stops servers)."""

    def on_step(self, record: StepRecord) -> None: ...

    def close(self) -> None: ...


class ObserverGroup:
    """Several observers behind one: each step goes to all, ``close`` closes all (even when one fails)."""

    def __init__(self, observers: Sequence[StepObserver]):
        self.observers = list(observers)

    def __bool__(self) -> bool:
        return bool(self.observers)

    def on_step(self, record: StepRecord) -> None:
        for observer in self.observers:
            observer.on_step(record)

    def close(self) -> None:
        errors: list[BaseException] = []
        for observer in self.observers:
            try:
                observer.close()
            except Exception as error:  # noqa: BLE001 - close the others, then re-raise the first
                errors.append(error)
        if errors:
            raise errors[0]

    def __enter__(self) -> ObserverGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def scan_points_in_robot_frame(scan: Any) -> NDArray[np.float64] | None:
    """(B, 2) end points of a ``vlmgloc.data.Scan`` in the robot frame, no-returns dropped; None without one."""
    if scan is None or not hasattr(scan, "ranges_array"):
        return None
    ranges, angles = scan.ranges_array(), scan.angles()
    ok = np.isfinite(ranges)
    return np.column_stack([ranges[ok] * np.cos(angles[ok]), ranges[ok] * np.sin(angles[ok])])


def vlm_latency_of(frame: Any) -> float | None:
    """The VLM latency that ``vlmgloc annotate`` stored with a frame (``frame.vlm.latency_s``), if any."""
    info = getattr(frame, "vlm", None)
    if isinstance(info, dict):
        value = info.get("latency_s")
        if isinstance(value, (int, float)) and math.isfinite(value):
            return float(value)
    return None


def step_record(
    index: int,
    frame: Any,
    estimate: Any,
    localizer: Any = None,
    scene_text: str | None = None,
    image: Path | bytes | None = None,
) -> StepRecord:
    """The record of one step of ``localizer`` on ``frame`` (a ``vlmgloc.data.Frame`` or alike).

    ``estimate`` is an ``Estimate`` or a ``vlmgloc.live.LivePose`` (``pose``, ``covariance``,
    ``converged``, ``spread_m``). Particles come from ``localizer.particles`` (``poses``,
    ``weights()``) where it has them; the covariance is the estimate's own (the one the localizer
    claims). ``scene_text`` is the scene string applied at this step (None: no semantic
    observation); ``image`` is the resolved image file (a dataset's frame holds a path relative to
    its sequence).
    """
    particles = weights = None
    cloud = getattr(localizer, "particles", None)
    if cloud is not None and hasattr(cloud, "poses") and hasattr(cloud, "weights"):
        particles = np.array(cloud.poses, dtype=np.float64)
        weights = np.array(cloud.weights(), dtype=np.float64)
    pose = None if estimate is None or estimate.pose is None else np.array(estimate.pose, dtype=np.float64)
    covariance = getattr(estimate, "covariance", None) if pose is not None else None
    gt = getattr(frame, "gt", None)
    return StepRecord(
        index=int(index),
        t=float(frame.t),
        pose=pose,
        covariance=covariance,
        converged=bool(getattr(estimate, "converged", False)),
        spread_m=float(getattr(estimate, "spread_m", math.inf)),
        particles=particles,
        weights=weights,
        scan_points=scan_points_in_robot_frame(getattr(frame, "scan", None)),
        gt=None if gt is None else np.asarray(gt, dtype=np.float64),
        scene_text=None if scene_text is None else str(scene_text),
        vlm_latency_s=vlm_latency_of(frame) if scene_text is not None else None,
        image=image,
    )
