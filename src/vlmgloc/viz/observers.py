"""The observers a command line asks for (live view, MCAP recording, particle recording), in one group.

``localize``, ``localize-bag`` and the ROS node call :func:`check_outputs` before any slow work and
:func:`run_observers` with their flags, and hand the group to whatever steps the localizer; the group
is a context manager that closes everything (stops the server, finishes the files) however the run
ends. Leaving it on an exception (an error, Ctrl-C) keeps every earlier recording and puts what this
run recorded beside it (:mod:`vlmgloc.viz.partial`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vlmgloc.errors import VisualizationError
from vlmgloc.maps import OccupancyMap
from vlmgloc.steps import ObserverGroup, StepObserver, StepRecord, scan_points_in_robot_frame

__all__ = ["run_observers", "check_output_names", "check_outputs", "RecordingGroup", "LivePoseFeed"]


def check_output_names(record: Path | None = None, save_particles: Path | None = None) -> None:
    """Refuse a ``--record`` that is not ``.mcap`` or a ``--save-particles`` that is not ``.npz`` (call it
    before the slow work, so a typo costs nothing)."""
    for path, suffix, option in ((record, ".mcap", "--record"), (save_particles, ".npz", "--save-particles")):
        if path is not None and Path(path).suffix.lower() != suffix:
            raise VisualizationError(f"{option} must name a {suffix} file", path=path)


def check_outputs(
    record: Path | None = None,
    save_particles: Path | None = None,
    *,
    inputs: Sequence[Path] = (),
    dataset: Any | None = None,
) -> None:
    """Refuse recordings with a wrong suffix, that are one of the run's ``inputs`` or inside one (an input
    bag's folder or ``.mcap``, an output bag folder), or that :meth:`vlmgloc.data.Dataset.check_output`
    refuses (the dataset's own files, ``sequences/``). Cheap: call it before anything slow."""
    check_output_names(record, save_particles)
    for path, option in ((record, "--record"), (save_particles, "--save-particles")):
        if path is None:
            continue
        target = Path(path).resolve()
        for item in inputs:
            source = Path(item).resolve()
            if target == source or source in target.parents:
                raise VisualizationError(
                    f"{option} {path} would write into {item}, which this run reads or writes; give a file outside it",
                    path=path,
                )
        if dataset is not None:
            dataset.check_output(path, option=option)


class RecordingGroup(ObserverGroup):
    """An :class:`ObserverGroup` whose ``with`` block, left on an exception, abandons the recordings
    (earlier files kept, this run's steps beside them) instead of finishing them into place."""

    def abandon(self) -> None:
        """Abandon every observer that can be (``abandon()``), close the others; re-raise the first error."""
        ObserverGroup([_Abandoning(observer) for observer in self.observers]).close()

    def __enter__(self) -> RecordingGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.abandon()


class _Abandoning:
    """An observer whose ``close`` is its ``abandon`` (when it has one): what :class:`RecordingGroup` closes."""

    def __init__(self, observer: StepObserver):
        self.observer = observer

    def on_step(self, record: StepRecord) -> None:
        self.observer.on_step(record)

    def close(self) -> None:
        abandon = getattr(self.observer, "abandon", None)
        if callable(abandon):
            abandon()
        else:
            self.observer.close()


def run_observers(
    occupancy_map: OccupancyMap,
    landmarks: Sequence[Any] = (),
    *,
    foxglove: bool = False,
    foxglove_port: int = 8765,
    foxglove_speed: float | None = None,
    record: Path | None = None,
    save_particles: Path | None = None,
    particles_cap: int = 1000,
    say: Callable[[str], None] | None = None,
) -> RecordingGroup:
    """A :class:`RecordingGroup` of what was asked for (empty, and falsy, when nothing was).

    Args:
        foxglove: serve the live view on ``ws://127.0.0.1:foxglove_port``.
        foxglove_speed: pace the steps to this multiple of data time (default: 1 when serving, so a
            recorded run plays at its own speed; 0, as fast as possible, when only recording).
        record: write the Foxglove channels into this MCAP file.
        save_particles: write per-frame particle clouds (at most ``particles_cap`` each) here.
        say: where to print the URL to open (e.g. a console's print).
    """
    observers: list[StepObserver] = []
    check_output_names(record, save_particles)
    try:
        if foxglove or record is not None:
            from vlmgloc.viz.foxglove_live import FoxglovePublisher

            speed = foxglove_speed if foxglove_speed is not None else (1.0 if foxglove else 0.0)
            publisher = FoxglovePublisher(
                occupancy_map, landmarks, port=foxglove_port if foxglove else None, record=record, speed=speed
            )
            observers.append(publisher)
            if say is not None and publisher.url is not None:
                say(
                    f"Foxglove live view on {publisher.url} (Foxglove: Open connection > Foxglove WebSocket; "
                    "layout: docs/foxglove-layout.json)"
                )
        if save_particles is not None:
            from vlmgloc.viz.particle_run import ParticleRecorder

            observers.append(ParticleRecorder(save_particles, cap=particles_cap))
    except BaseException:
        RecordingGroup(observers).abandon()
        raise
    return RecordingGroup(observers)


class LivePoseFeed:
    """Turns a live run into :class:`StepRecord`s for an observer: a ``vlmgloc.live.LiveObserver``.

    Each ``LivePose`` (stamp, pose, covariance, state, spread, scene text, semantic delay) becomes one
    record, with the particle cloud from ``live.particle_cloud()`` and the latest scan and image the
    driver passed on (:meth:`on_scan`, :meth:`on_image`). The VLM latency published is the live core's
    semantic delay: scan stamp minus image capture stamp of the description applied.
    """

    def __init__(self, live: Any, observer: StepObserver):
        self.live = live
        self.observer = observer
        self.steps = 0
        self._scan_points: np.ndarray | None = None
        self._image: tuple[bytes, str] | None = None

    def on_scan(self, stamp: float, scan: Any) -> None:
        """The scan the live core is about to be given (a ``vlmgloc.data.Scan``)."""
        self._scan_points = scan_points_in_robot_frame(scan)

    def on_image(self, stamp: float, image: bytes) -> None:
        """A camera image (encoded bytes, format sniffed) to publish with the next step."""
        data = bytes(image)
        self._image = (data, _image_format(data))

    def __call__(self, live_pose: Any) -> None:
        particles = weights = None
        cloud = getattr(self.live, "particle_cloud", None)
        if callable(cloud):
            particles, weights = cloud()
        applied = bool(getattr(live_pose, "semantic_applied", False))
        delay = float(getattr(live_pose, "semantic_delay_s", math.nan))
        image, self._image = self._image, None
        pose = getattr(live_pose, "pose", None)
        self.observer.on_step(
            StepRecord(
                index=self.steps,
                t=float(live_pose.stamp),
                pose=None if pose is None else np.asarray(pose, dtype=float),
                covariance=getattr(live_pose, "covariance", None),
                converged=bool(getattr(live_pose, "converged", False)),
                spread_m=float(getattr(live_pose, "spread_m", math.inf)),
                particles=particles,
                weights=weights,
                scan_points=self._scan_points,
                scene_text=str(live_pose.scene_text) if applied else None,
                vlm_latency_s=delay if applied and math.isfinite(delay) else None,
                image=None if image is None else image[0],
                image_format=None if image is None else image[1],
            )
        )
        self.steps += 1


def _image_format(data: bytes) -> str:
    """``"png"``, ``"webp"`` or ``"jpeg"`` from an encoded image's first bytes (JPEG when unsure)."""
    if data.startswith(b"\x89PNG"):
        return "png"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return "jpeg"
