"""``OUT.states.jsonl``: what a localizer claimed at every frame, beside its ``OUT.tum`` estimate.

One JSON object per frame, in time order: ``{"t", "state", "pose": [x, y, theta] or null,
"covariance": 3x3 nested list or null, "withheld": a string or null}``. ``state`` is one of ``searching``,
``converged``, ``lost``, ``recovering`` (``vlmgloc.live.LiveState``); ``withheld`` (optional when read)
says why a frame is not ``converged`` (``vlmgloc.live.LivePose.withheld``). The file is what the trust metrics (held
share, false-confident share, ellipse coverage; ``vlmgloc.eval.metrics``) are computed from, so any
tool that writes it can be evaluated the same way.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import TrajectoryError
from vlmgloc.jsonio import atomic_write_text, dumps_json

__all__ = [
    "STATES",
    "FrameState",
    "StateTrack",
    "ClaimSummary",
    "claim_summary",
    "states_path",
    "write_states",
    "read_states",
]

STATES = ("searching", "converged", "lost", "recovering")


@dataclass(frozen=True)
class FrameState:
    """One frame's claim: its time, state, pose (or None), 3x3 covariance (or None) and why it is not
    ``converged`` (or None)."""

    t: float
    state: str
    pose: NDArray[np.float64] | None = None
    covariance: NDArray[np.float64] | None = None
    withheld: str | None = None

    def to_dict(self) -> dict[str, object]:
        return {
            "t": float(self.t),
            "state": str(self.state),
            "pose": None if self.pose is None else [float(v) for v in self.pose],
            "covariance": None if self.covariance is None else np.asarray(self.covariance, dtype=float).tolist(),
            "withheld": self.withheld,
        }


@dataclass(frozen=True)
class StateTrack:
    """A whole states file as arrays: ``t`` (N,), ``state`` (N,) str, ``poses`` (N, 3) and
    ``covariances`` (N, 3, 3), NaN where a frame had none."""

    t: NDArray[np.float64]
    state: NDArray[np.str_]
    poses: NDArray[np.float64]
    covariances: NDArray[np.float64]

    @property
    def converged(self) -> NDArray[np.bool_]:
        """(N,) True where the localizer said ``converged``."""
        return np.asarray(self.state == "converged", dtype=bool)

    @classmethod
    def from_states(cls, states: Sequence[FrameState]) -> StateTrack:
        n = len(states)
        poses = np.full((n, 3), np.nan)
        covariances = np.full((n, 3, 3), np.nan)
        for i, s in enumerate(states):
            if s.pose is not None:
                poses[i] = s.pose
            if s.covariance is not None:
                covariances[i] = s.covariance
        return cls(
            np.array([s.t for s in states], dtype=np.float64),
            np.array([s.state for s in states], dtype=np.str_),
            poses,
            covariances,
        )


NOT_RECORDED = "not recorded"
"""What :func:`claim_summary` calls a frame that is not ``converged`` and names no reason (a file
written before ``withheld``, a frame before the first filter step)."""


@dataclass(frozen=True)
class ClaimSummary:
    """How often a run claimed ``converged`` and, over the other frames, why not."""

    frames: int
    converged_share: float
    withheld_shares: tuple[tuple[str, float], ...]
    """(reason, share of the frames not converged), heaviest first."""

    def describe(self, top: int = 4) -> str:
        """One line for a terminal: the converged share and the ``top`` reasons."""
        if not self.frames:
            return "no frames"
        line = f"converged on {100 * self.converged_share:.0f} % of {self.frames} frames"
        if not self.withheld_shares:
            return line
        reasons = ", ".join(f"{name} {100 * share:.0f} %" for name, share in self.withheld_shares[:top])
        return f"{line}; the others withheld by {reasons}"


def claim_summary(states: Sequence[FrameState]) -> ClaimSummary:
    """The share of ``states`` claimed ``converged`` and each ``withheld`` reason's share of the rest."""
    others = Counter(s.withheld or NOT_RECORDED for s in states if s.state != "converged")
    rest = sum(others.values())
    converged = len(states) - rest
    return ClaimSummary(
        len(states),
        converged / len(states) if states else 0.0,
        tuple((name, count / rest) for name, count in others.most_common()),
    )


def states_path(estimate_path: str | Path) -> Path:
    """``OUT.states.jsonl`` beside ``OUT.tum``."""
    path = Path(estimate_path)
    return path.with_name(path.stem + ".states.jsonl")


def write_states(path: str | Path, states: Iterable[FrameState]) -> Path:
    """Write ``states`` as JSON lines, atomically (a crash leaves the old file or the new one)."""
    return atomic_write_text(path, "".join(dumps_json(s.to_dict()) + "\n" for s in states))


def _numbers(value: object, shape: tuple[int, ...], what: str, path: Path, line: int) -> NDArray[np.float64] | None:
    """``value`` as a finite array of ``shape`` (``what`` names it in the error), None for null."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise TrajectoryError(
            f"'{what}' must be {_shape_words(shape)} finite numbers or null, got {value!r}", path, line
        )
    return arr


def _shape_words(shape: tuple[int, ...]) -> str:
    return " x ".join(str(n) for n in shape)


def read_states(path: str | Path) -> list[FrameState]:
    """Read a states file; a malformed line is a :class:`TrajectoryError` naming the file and line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise TrajectoryError(f"cannot read the states file: {error}", path=path) from None
    out: list[FrameState] = []
    previous = -math.inf
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            raise TrajectoryError(f"not JSON ({error.msg})", path=path, line=number) from None
        if not isinstance(record, dict):
            raise TrajectoryError("each line must be a JSON object", path=path, line=number)
        t = record.get("t")
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
            raise TrajectoryError(f"'t' must be a finite number, got {t!r}", path=path, line=number)
        if t < previous:
            raise TrajectoryError(f"'t' goes back in time ({t} after {previous})", path=path, line=number)
        previous = float(t)
        state = record.get("state")
        if state not in STATES:
            raise TrajectoryError(f"'state' must be one of {', '.join(STATES)}, got {state!r}", path=path, line=number)
        pose = _numbers(record.get("pose"), (3,), "pose", path, number)
        covariance = _numbers(record.get("covariance"), (3, 3), "covariance", path, number)
        withheld = record.get("withheld")
        if withheld is not None and not isinstance(withheld, str):
            raise TrajectoryError(f"'withheld' must be a string or null, got {withheld!r}", path=path, line=number)
        out.append(FrameState(float(t), str(state), pose, covariance, withheld))
    return out
