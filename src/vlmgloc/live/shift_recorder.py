"""Record a shift of the live core as an update run for ``vlmgloc update-map``.

A :class:`ShiftRecorder` watches a :class:`vlmgloc.live.LiveLocalizer` (an observer of its
:class:`LivePose` stream) and writes one sequence folder of the dataset contract:

- ``frames.jsonl``: ``t``, ``odom``, ``scan`` and ``annotation`` of each filter step, no ``gt``;
- ``states.jsonl``: what the localizer claimed at each frame (``vlmgloc.data.states``);
- ``estimates.tum``: the poses of those claims.

A VLM answer arrives after its image was captured, so frames are held for ``window_s`` before they are
written and each annotation joins the held frame nearest its capture stamp. Frames and states are
appended and flushed as they leave the window (a crash loses at most the window), and nothing that
is already in the folder is overwritten: a folder that holds a recording is refused.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from vlmgloc.data.states import FrameState
from vlmgloc.data.tum import write_tum
from vlmgloc.errors import DatasetError
from vlmgloc.jsonio import dumps_json

if TYPE_CHECKING:
    from vlmgloc.data import Scan
    from vlmgloc.live.core import LiveLocalizer
    from vlmgloc.live.pose import LivePose

log = logging.getLogger(__name__)

__all__ = ["ShiftRecorder", "FRAMES_FILE", "STATES_FILE", "ESTIMATES_FILE"]

FRAMES_FILE = "frames.jsonl"
STATES_FILE = "states.jsonl"
ESTIMATES_FILE = "estimates.tum"


class ShiftRecorder:
    """Write the (pose, state, annotation) stream of a shift into ``folder`` as an update run.

    Args:
        folder: the sequence folder to create (e.g. ``DATASET/sequences/update_07``; list it under
            ``sequences.update`` in ``dataset.yaml`` to use it).
        window_s: how long frames wait for late VLM answers before they are written.
        annotation_tolerance_s: an annotation joins a held frame at most this far from its capture stamp.
        every_step_only: write only frames where the filter stepped (plus frames that carry an annotation).
    """

    def __init__(
        self,
        folder: str | Path,
        window_s: float = 30.0,
        annotation_tolerance_s: float = 0.5,
        every_step_only: bool = True,
    ):
        self.folder = Path(folder)
        for name in (FRAMES_FILE, STATES_FILE, ESTIMATES_FILE):
            if (self.folder / name).exists():
                raise DatasetError(
                    f"{name} exists: this folder holds a recording already; give a new folder", path=self.folder
                )
        self.folder.mkdir(parents=True, exist_ok=True)
        self.window_s = float(window_s)
        self.tolerance_s = float(annotation_tolerance_s)
        self.every_step_only = every_step_only
        self._lock = threading.Lock()
        self._held: deque[dict[str, Any]] = deque()
        self._scans: dict[float, dict[str, Any]] = {}
        self._last_t = -math.inf
        self._frames: IO[str] | None = (self.folder / FRAMES_FILE).open("x", encoding="utf-8")
        self._states: IO[str] | None = (self.folder / STATES_FILE).open("x", encoding="utf-8")
        self._t: list[float] = []
        self._poses: list[list[float]] = []
        self.frames_written = 0
        self.annotations_dropped = 0

    # ----------------------------------------------------------------- inputs
    def on_scan(self, stamp: float, scan: Scan) -> None:
        """The scan the next :class:`LivePose` at ``stamp`` was computed from (call before ``live.on_scan``)."""
        data = scan.model_dump(mode="json", exclude_none=True) if hasattr(scan, "model_dump") else None
        if data is not None:
            with self._lock:
                self._scans[float(stamp)] = data
                while len(self._scans) > 64:
                    self._scans.pop(next(iter(self._scans)))

    def on_annotation(self, stamp: float, annotation: dict[str, Any]) -> None:
        """A VLM answer (the contract's ``annotation``) about the image captured at ``stamp``."""
        with self._lock:
            best: dict[str, Any] | None = None
            for frame in self._held:
                gap = abs(frame["t"] - stamp)
                if gap <= self.tolerance_s and "annotation" not in frame and (best is None or gap < best["_gap"]):
                    frame["_gap"] = gap
                    best = frame
            if best is None:
                self.annotations_dropped += 1
                if self.annotations_dropped in (1, 10, 100):
                    log.warning(
                        "annotation at %.3f s has no held frame within %.2f s: dropped", stamp, self.tolerance_s
                    )
                return
            best["annotation"] = dict(annotation)

    def __call__(self, live: LivePose) -> None:
        """The observer: hold one frame per :class:`LivePose` (odometry, scan, claimed state and pose)."""
        with self._lock:
            if self._frames is None or not live.stamp > self._last_t:
                return
            self._last_t = live.stamp
            frame: dict[str, Any] = {
                "t": float(live.stamp),
                "odom": [float(v) for v in live.odom],
                "_updated": bool(live.updated),
                "_state": FrameState(
                    float(live.stamp),
                    str(live.state.value),
                    None if live.pose is None else np.asarray(live.pose, dtype=np.float64),
                    None if live.covariance is None else np.asarray(live.covariance, dtype=np.float64),
                    live.withheld,
                ),
            }
            scan = self._scans.pop(float(live.stamp), None)
            if scan is not None:
                frame["scan"] = scan
            self._held.append(frame)
            self._flush(live.stamp - self.window_s)

    def attach(self, live: LiveLocalizer) -> Callable[[], None]:
        """Observe ``live`` and record the annotations its perceiver turns into observations.

        Returns a function that detaches the recorder again. Scans still come through :meth:`on_scan`
        (the live core's observers see poses, not scans).
        """
        remove = live.add_observer(self)
        perceiver = live.perceiver
        if perceiver is None:
            return remove
        original = perceiver.observation

        def recording(annotation: dict[str, Any] | None, stamp: float) -> Any:
            if annotation is not None:
                self.on_annotation(stamp, annotation)
            return original(annotation, stamp)

        perceiver.observation = recording  # type: ignore[method-assign]  # describe() calls self.observation

        def detach() -> None:
            remove()
            perceiver.observation = original  # type: ignore[method-assign]

        return detach

    # ----------------------------------------------------------------- output
    def _flush(self, before: float) -> None:
        if self._frames is None or self._states is None:
            return
        wrote = False
        while self._held and self._held[0]["t"] < before:
            frame = self._held.popleft()
            state: FrameState = frame.pop("_state")
            updated = frame.pop("_updated")
            frame.pop("_gap", None)
            if self.every_step_only and not updated and "annotation" not in frame:
                continue
            self._frames.write(dumps_json(frame, ensure_ascii=True) + "\n")
            self._states.write(dumps_json(state.to_dict()) + "\n")
            if state.pose is not None:
                self._t.append(state.t)
                self._poses.append([float(v) for v in state.pose])
            self.frames_written += 1
            wrote = True
        if wrote:
            self._frames.flush()
            self._states.flush()
            write_tum(self.folder / ESTIMATES_FILE, self._t, np.asarray(self._poses).reshape(-1, 3))

    def close(self) -> Path:
        """Write every held frame and close the files; returns the folder."""
        with self._lock:
            self._flush(math.inf)
            for handle in (self._frames, self._states):
                if handle is not None:
                    handle.close()
            self._frames = self._states = None
            if not (self.folder / ESTIMATES_FILE).exists():
                write_tum(self.folder / ESTIMATES_FILE, [], np.zeros((0, 3)))
        log.info("shift recorded: %d frames in %s", self.frames_written, self.folder)
        return self.folder
