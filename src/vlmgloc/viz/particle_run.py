"""Per-frame particle clouds of a run (``vlmgloc localize --save-particles RUN.npz``), for replays.

:class:`ParticleRecorder` is a :class:`~vlmgloc.steps.StepObserver`: each step it keeps at most
``cap`` particles (evenly thinned, weights renormalized over the kept ones) as float32, with the
step's time, estimate, ground truth and scene text; ``close`` writes one compressed ``.npz``
(no pickles) atomically. :func:`load_particle_run` reads it back as a :class:`ParticleRun`.

File layout (``format_version`` 1): ``t (F,)``, ``offsets (F+1,)`` into ``poses (P, 3) float32`` and
``weights (P,) float32``, ``estimate (F, 3)`` and ``gt (F, 3)`` (NaN rows: none), ``scene_text (F,)``
unicode with ``has_scene (F,)`` marking the steps that had a semantic update, ``cap``.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import VisualizationError
from vlmgloc.steps import StepRecord
from vlmgloc.viz.drawing import display_subset
from vlmgloc.viz.partial import finish_partial

__all__ = ["ParticleRecorder", "ParticleRun", "load_particle_run", "DEFAULT_CAP", "FORMAT_VERSION"]

DEFAULT_CAP = 1000
FORMAT_VERSION = 1


@dataclass(frozen=True)
class ParticleRun:
    """A recorded run: F frames, each with up to ``cap`` particles."""

    t: NDArray[np.float64]
    offsets: NDArray[np.int64]
    poses: NDArray[np.float32]
    weights: NDArray[np.float32]
    estimate: NDArray[np.float64]
    gt: NDArray[np.float64]
    scene_text: list[str | None]
    cap: int

    def __len__(self) -> int:
        return len(self.t)

    def frame(self, i: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(poses (n, 3), weights (n,)) of frame ``i``."""
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        return self.poses[a:b], self.weights[a:b]


class ParticleRecorder:
    """Collects per-step particle clouds and writes them to ``path`` on ``close``.

    Args:
        path: the ``.npz`` to write (parent folders are made); None keeps the run in memory only (:meth:`run`).
        cap: at most this many particles per frame (0: keep all).
    """

    def __init__(self, path: str | Path | None, cap: int = DEFAULT_CAP):
        if cap < 0:
            raise VisualizationError(f"the particle cap must be >= 0, got {cap}")
        self.path = None if path is None else Path(path)
        self.cap = int(cap)
        self._t: list[float] = []
        self._poses: list[NDArray[np.float32]] = []
        self._weights: list[NDArray[np.float32]] = []
        self._estimate: list[NDArray[np.float64]] = []
        self._gt: list[NDArray[np.float64]] = []
        self._text: list[str | None] = []
        self.closed = False

    def on_step(self, record: StepRecord) -> None:
        poses = np.zeros((0, 3)) if record.particles is None else np.asarray(record.particles)
        weights = (
            np.full(len(poses), 1.0 / max(len(poses), 1)) if record.weights is None else np.asarray(record.weights)
        )
        pick = display_subset(len(poses), self.cap)
        kept_w = weights[pick].astype(np.float64)
        total = kept_w.sum()
        kept_w = kept_w / total if total > 0 else np.full(len(pick), 1.0 / max(len(pick), 1))
        self._t.append(float(record.t))
        self._poses.append(poses[pick].astype(np.float32))
        self._weights.append(kept_w.astype(np.float32))
        self._estimate.append(np.full(3, np.nan) if record.pose is None else np.asarray(record.pose, dtype=np.float64))
        self._gt.append(np.full(3, np.nan) if record.gt is None else np.asarray(record.gt, dtype=np.float64))
        self._text.append(record.scene_text)

    def run(self) -> ParticleRun:
        """What was recorded so far, in memory (what :func:`load_particle_run` gives back from the file)."""
        counts = np.array([len(p) for p in self._poses], dtype=np.int64)
        return ParticleRun(
            t=np.array(self._t, dtype=np.float64),
            offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            poses=np.concatenate(self._poses).reshape(-1, 3) if self._poses else np.zeros((0, 3), np.float32),
            weights=np.concatenate(self._weights) if self._weights else np.zeros(0, np.float32),
            estimate=np.stack(self._estimate) if self._estimate else np.zeros((0, 3)),
            gt=np.stack(self._gt) if self._gt else np.zeros((0, 3)),
            scene_text=list(self._text),
            cap=self.cap,
        )

    def close(self) -> None:
        """Write the file (atomically); a recorder that saw no step, or has no path, writes nothing."""
        self._finish(complete=True)

    def abandon(self) -> None:
        """The run failed or was interrupted: an earlier file at ``path`` is kept and the frames recorded
        go to ``STEM.interrupted.npz`` beside it (see :mod:`vlmgloc.viz.partial`)."""
        self._finish(complete=False)

    def _finish(self, complete: bool) -> None:
        if self.closed:
            return
        self.closed = True
        if not self._t or self.path is None:
            return
        run = self.run()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp.npz")
        np.savez_compressed(
            tmp,
            format_version=np.array(FORMAT_VERSION),
            cap=np.array(self.cap),
            t=run.t,
            offsets=run.offsets,
            poses=run.poses,
            weights=run.weights,
            estimate=run.estimate,
            gt=run.gt,
            scene_text=np.array([s or "" for s in run.scene_text], dtype=str),
            has_scene=np.array([s is not None for s in run.scene_text], dtype=bool),
        )
        finish_partial(tmp, self.path, complete, len(self._t), "particle recording")


def load_particle_run(path: str | Path) -> ParticleRun:
    """Read a file written by :class:`ParticleRecorder` (clear errors for anything else)."""
    path = Path(path)
    if not path.is_file():
        raise VisualizationError("particle recording not found", path=path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {name: npz[name] for name in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise VisualizationError(f"not a particle recording ({error})", path=path) from None
    missing = {"format_version", "t", "offsets", "poses", "weights", "estimate", "gt", "scene_text", "has_scene"} - set(
        data
    )
    if missing:
        raise VisualizationError(
            f"not a particle recording (missing {', '.join(sorted(missing))}); "
            "write one with `vlmgloc localize --save-particles`",
            path=path,
        )
    if int(data["format_version"]) != FORMAT_VERSION:
        raise VisualizationError(
            f"unsupported particle recording format_version {int(data['format_version'])} "
            f"(this vlmgloc reads {FORMAT_VERSION})",
            path=path,
        )
    t, offsets = np.asarray(data["t"], dtype=np.float64), np.asarray(data["offsets"], dtype=np.int64)
    n = len(t)
    poses = np.asarray(data["poses"], dtype=np.float32)
    if (
        offsets.shape != (n + 1,)
        or offsets[0] != 0
        or np.any(np.diff(offsets) < 0)
        or offsets[-1] != len(poses)
        or poses.ndim != 2
        or poses.shape[1] != 3
        or len(data["weights"]) != len(poses)
        or data["estimate"].shape != (n, 3)
        or data["gt"].shape != (n, 3)
        or len(data["scene_text"]) != n
    ):
        raise VisualizationError("particle recording is inconsistent (array sizes do not match)", path=path)
    texts = [str(s) if has else None for s, has in zip(data["scene_text"], data["has_scene"])]
    cap = int(data["cap"]) if "cap" in data else 0
    return ParticleRun(
        t,
        offsets,
        poses,
        np.asarray(data["weights"], dtype=np.float32),
        np.asarray(data["estimate"], dtype=np.float64),
        np.asarray(data["gt"], dtype=np.float64),
        texts,
        cap,
    )
