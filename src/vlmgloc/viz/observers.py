"""The observers a command line asks for (live view, MCAP recording, particle recording), in one group.

``localize``, ``localize-bag`` and the ROS node call :func:`run_observers` with their flags and hand
the group to whatever steps the localizer; the group is a context manager that closes everything
(stops the server, finishes the files) however the run ends.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vlmgloc.errors import VisualizationError
from vlmgloc.maps import OccupancyMap
from vlmgloc.steps import ObserverGroup, StepObserver

__all__ = ["run_observers"]


def run_observers(occupancy_map: OccupancyMap, landmarks: Sequence[Any] = (), *, foxglove: bool = False,
                  foxglove_port: int = 8765, foxglove_speed: float | None = None, record: Path | None = None,
                  save_particles: Path | None = None, particles_cap: int = 1000,
                  say: Callable[[str], None] | None = None) -> ObserverGroup:
    """An :class:`ObserverGroup` of what was asked for (empty, and falsy, when nothing was).

    Args:
        foxglove: serve the live view on ``ws://127.0.0.1:foxglove_port``.
        foxglove_speed: pace the steps to this multiple of data time (default: 1 when serving, so a
            recorded run plays at its own speed; 0, as fast as possible, when only recording).
        record: write the Foxglove channels into this MCAP file.
        save_particles: write per-frame particle clouds (at most ``particles_cap`` each) here.
        say: where to print the URL to open (e.g. a console's print).
    """
    observers: list[StepObserver] = []
    for path, suffix in ((record, ".mcap"), (save_particles, ".npz")):
        if path is not None and path.suffix.lower() != suffix:
            raise VisualizationError(f"this file must end in {suffix}", path=path)
    try:
        if foxglove or record is not None:
            from vlmgloc.viz.foxglove_live import FoxglovePublisher

            speed = foxglove_speed if foxglove_speed is not None else (1.0 if foxglove else 0.0)
            publisher = FoxglovePublisher(occupancy_map, landmarks, port=foxglove_port if foxglove else None,
                                          record=record, speed=speed)
            observers.append(publisher)
            if say is not None and publisher.url is not None:
                say(f"Foxglove live view on {publisher.url} (Foxglove: Open connection > Foxglove WebSocket; "
                    "layout: docs/foxglove-layout.json)")
        if save_particles is not None:
            from vlmgloc.viz.particle_run import ParticleRecorder

            observers.append(ParticleRecorder(save_particles, cap=particles_cap))
    except BaseException:
        ObserverGroup(observers).close()
        raise
    return ObserverGroup(observers)
