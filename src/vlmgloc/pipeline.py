"""Recorded frames through the live core: the one loop ``vlmgloc localize``, the evaluation, the demo
and the benchmarks run, the same one a robot runs (``vlmgloc.live.LiveLocalizer``).

:func:`replay_frames` feeds a sequence's frames to a ``LiveLocalizer`` at bag time (``threaded=False``,
deterministic), per frame in this order: ``on_odometry(t, odom)``, then the frame's semantics
(``on_observation`` of its precomputed observation, or ``on_annotation`` of its annotation), then
``on_scan(t, scan)``; a frame without a scan still steps (``on_scan(t, None)``: odometry and
semantics only). The live core's rules decide the rest: the motion gate (``config.gate``, nav2's
update_min_d / update_min_a), a forced step on every applied semantic observation, the state machine.
Which frames carry semantics is the paper's rule, every ``semantic.semantic_interval``-th annotated
frame (``vlmgloc.semantic.observations``); recorded annotations are never rate-limited by
``vlm_period_s`` (that limit is for VLM requests of live images).

:func:`run` is the driver of one recorded sequence (kiss-icp's ``pipeline.run()`` is the model):
:func:`vlmgloc.localization.open_localization` -> observations -> :func:`replay_frames` -> the TUM
estimate, ``OUT.states.jsonl`` (``vlmgloc.data.states``) and the resolved config.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Method
from vlmgloc.config import Config
from vlmgloc.data.states import FrameState, states_path, write_states
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.localization import Localization, check_method, open_localization
from vlmgloc.steps import StepObserver, step_record

if TYPE_CHECKING:
    from vlmgloc.data import Dataset, Frame
    from vlmgloc.live import LiveLocalizer, LiveParams, LivePose

__all__ = ["SequenceRun", "PipelineResult", "replay_frames", "write_estimate", "run"]


@dataclass
class SequenceRun:
    """What :func:`replay_frames` returns.

    Attributes:
        t: (N,) frame times.
        estimates: (N, 3) published poses, NaN rows where the live core had none.
        poses: the N ``LivePose``s (None for a frame the live core skipped: no odometry at its stamp).
        step_s: seconds spent inside the filter steps (``LivePose.filter_s``; scans are turned into
            ``PreparedScan``s, the beam subsample, before the clock starts).
    """

    t: NDArray[np.float64]
    estimates: NDArray[np.float64]
    poses: list[LivePose | None]
    step_s: float

    @property
    def hz(self) -> float:
        return len(self.t) / self.step_s if self.step_s > 0 else math.inf

    @property
    def updates(self) -> int:
        """Frames that ran a filter step (the others were below the motion gate)."""
        return sum(p is not None and p.updated for p in self.poses)

    @property
    def semantic_steps(self) -> int:
        """Frames at which a semantic observation was applied."""
        return sum(p is not None and p.semantic_applied for p in self.poses)

    def states(self) -> list[FrameState]:
        """Per frame: the live core's state, pose and covariance (``OUT.states.jsonl``)."""
        out = []
        for t, pose in zip(self.t, self.poses):
            if pose is None:
                out.append(FrameState(float(t), "searching"))
            else:
                out.append(FrameState(float(t), pose.state.value, pose.pose, pose.covariance, pose.withheld))
        return out


def replay_frames(
    live: LiveLocalizer,
    frames: Sequence[Frame],
    observations: Sequence[SemanticObservation | None] | None = None,
    *,
    progress: bool | Callable[[int], None] = False,
    observer: StepObserver | None = None,
    image_of: Callable[[Frame], Path | None] | None = None,
) -> SequenceRun:
    """Feed ``frames`` to ``live`` at their own stamps and collect its answers.

    Args:
        live: a fresh ``LiveLocalizer`` (``threaded=False`` for a deterministic replay).
        frames: ``vlmgloc.data.Frame``s in time order.
        observations: one entry per frame (``SemanticObservationBuilder.build_observations``), offered
            with ``on_observation``; None: each annotated frame's annotation goes to ``on_annotation``
            (needs ``live.perceiver``; the live core applies every ``semantic_interval``-th), and
            without a perceiver no semantics (AMCL).
        progress: True for a rich progress bar, or a callback given the number of frames done.
        observer: given a :class:`vlmgloc.steps.StepRecord` after each frame (live view, particle
            recorder; outside the timed filter step). The caller closes it.
        image_of: the image file of a frame (e.g. ``Sequence.image_path``), for the observer.
    """
    n = len(frames)
    if observations is not None and len(observations) != n:
        raise LocalizationError(f"{len(observations)} observations for {n} frames")
    t = np.array([f.t for f in frames], dtype=np.float64)
    estimates = np.full((n, 3), np.nan)
    poses: list[LivePose | None] = []
    step_s = 0.0
    bar = None
    if progress is True:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        bar = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            transient=True,
        )
        task = bar.add_task("localizing", total=n)
        bar.start()
    try:
        for i, frame in enumerate(frames):
            stamp = float(frame.t)
            live.on_odometry(stamp, frame.odom_array())
            if observations is not None:
                observation = observations[i]
                if observation is not None:
                    live.on_observation(stamp, observation)
            elif frame.annotation is not None and live.perceiver is not None:
                live.on_annotation(stamp, frame.annotation)
            pose = live.on_scan(stamp, frame.scan)
            poses.append(pose)
            if pose is not None:
                step_s += pose.filter_s
                if pose.pose is not None:
                    estimates[i] = pose.pose
            if observer is not None:
                image = image_of(frame) if image_of is not None else None
                applied = pose is not None and pose.semantic_applied
                scene = pose.scene_text if pose is not None and applied else None
                observer.on_step(step_record(i, frame, pose, live.filter, scene, image))
            if bar is not None:
                bar.update(task, advance=1)
            elif callable(progress):
                progress(i + 1)
    finally:
        if bar is not None:
            bar.stop()
    return SequenceRun(t, estimates, poses, step_s)


@dataclass
class PipelineResult:
    """What :func:`run` did: the run itself and the files it wrote."""

    run: SequenceRun
    method: Method
    observations: list[SemanticObservation | None] | None
    estimate_path: Path | None = None
    states_path: Path | None = None
    config_path: Path | None = None

    @property
    def has_pose(self) -> NDArray[np.bool_]:
        """(N,) frames with an estimate."""
        return np.all(np.isfinite(self.run.estimates), axis=1)

    @property
    def semantic_steps(self) -> int:
        return self.run.semantic_steps


def write_estimate(out: Path, run: SequenceRun, config: Config | None = None) -> tuple[Path, Path, Path | None]:
    """The TUM estimate (frames before the first estimate are absent), ``<stem>.states.jsonl`` beside
    it (every frame) and, given ``config``, the resolved config as ``<stem>.config.yaml``."""
    from vlmgloc.config import save_config
    from vlmgloc.data import write_tum

    has_pose = np.all(np.isfinite(run.estimates), axis=1)
    write_tum(out, run.t[has_pose], run.estimates[has_pose])
    states = write_states(states_path(out), run.states())
    config_path = None if config is None else save_config(config, out.with_name(out.stem + ".config.yaml"))
    return out, states, config_path


def run(
    dataset: Dataset,
    sequence: str,
    method: str,
    config: Config,
    *,
    seed: int = 0,
    out: Path | None = None,
    save_config: bool = True,
    frames: Sequence[Frame] | None = None,
    localization: Localization | None = None,
    observations: Sequence[SemanticObservation | None] | None = None,
    params: LiveParams | None = None,
    progress: bool | Callable[[int], None] = False,
    observer: StepObserver | None = None,
) -> PipelineResult:
    """Localize one recorded sequence through the live core: set up -> observations -> replay -> write.

    Whatever the caller already holds is used as given (the evaluation passes its cached frames,
    setup and observations); the rest is made here: the sequence's frames, the setup
    (:func:`open_localization`: semantic map, the encoder it was built with) and the observations.
    The filter's random draws all come from ``np.random.default_rng(seed)``, so the poses equal those
    of ``LiveLocalizer(..., seed=seed)`` fed the same frames.

    Args:
        out: write the estimate trajectory here (TUM), ``OUT.states.jsonl`` beside it and, with
            ``save_config``, the resolved config.
        params: the live core's settings (default ``LiveParams()``: the config's motion gate).
        observer: given each step (:func:`replay_frames`; the live view, particle recordings).
    """
    chosen = check_method(method)
    if frames is None:
        frames = dataset.sequence(sequence).load()
    if not frames:
        raise LocalizationError(f"sequence '{sequence}' has no usable frames", path=dataset.root)
    if localization is None:
        localization = open_localization(dataset, chosen, config)
    if localization.method != chosen:
        raise LocalizationError(f"the setup is for '{localization.method}', not '{chosen}'")
    if not localization.semantic:
        observations = None
    elif observations is None:
        observations = localization.observations(frames)
    live = localization.live(params, seed=seed)
    try:
        result = replay_frames(
            live,
            frames,
            observations,
            progress=progress,
            observer=observer,
            image_of=dataset.sequence(sequence).image_path if observer is not None else None,
        )
    finally:
        live.close()
    estimate = states = config_path = None
    if out is not None:
        estimate, states, config_path = write_estimate(out, result, config if save_config else None)
    return PipelineResult(
        result, chosen, None if observations is None else list(observations), estimate, states, config_path
    )
