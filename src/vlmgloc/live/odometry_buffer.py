"""A bounded, time-ordered odometry history with SE(2) interpolation at any stamp inside it.

Physically impossible samples are refused with a one-line warning (not stored): a position more than
:data:`MAX_ODOM_COORDINATE_M` from the origin (what the dataset reader refuses too), or a jump from the
newest sample faster than :data:`MAX_ODOM_SPEED_M_S` (plus :data:`ODOM_JUMP_SLACK_M` of noise). One
corrupt message (``[1e12, -1e12, 0]``) therefore never reaches the filter. When the odometry frame
itself was reset (a driver restart re-zeroes it), the new samples agree with each other:
:data:`ODOM_RESET_SAMPLES` consecutive refused samples that are consistent among themselves are taken
as a restart (the history is cleared, as when time jumps back).
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import se2_compose, se2_relative

__all__ = ["OdometryBuffer", "MAX_ODOM_COORDINATE_M", "MAX_ODOM_SPEED_M_S", "ODOM_JUMP_SLACK_M", "ODOM_RESET_SAMPLES"]

log = logging.getLogger(__name__)

TIME_JUMP_BACK_S = 1.0
"""An odometry stamp this far before the newest one means time restarted (a bag loop, a sim reset)."""

MAX_ODOM_COORDINATE_M = 1e7
"""An odometry position farther than this from the odometry origin is refused (no robot drives 10,000 km)."""

MAX_ODOM_SPEED_M_S = 50.0
"""An odometry jump faster than this between two samples is refused (180 km/h: no indoor robot)."""

ODOM_JUMP_SLACK_M = 1.0
"""Translation allowed on top of the speed bound (noise between samples a few microseconds apart)."""

ODOM_RESET_SAMPLES = 5
"""This many refused jumps in a row that agree with each other are an odometry restart, not noise."""


def _jump_is_plausible(t0: float, p0: NDArray[np.float64], t1: float, p1: NDArray[np.float64]) -> bool:
    step = math.hypot(float(p1[0] - p0[0]), float(p1[1] - p0[1]))
    return step <= MAX_ODOM_SPEED_M_S * abs(t1 - t0) + ODOM_JUMP_SLACK_M


class OdometryBuffer:
    """Odometry poses by stamp; :meth:`at` interpolates, :meth:`add` keeps ``horizon_s`` of history.

    A stamp older than the newest one is ignored (logged once per burst); one more than
    :data:`TIME_JUMP_BACK_S` older clears the history (time restarted), which :meth:`add` reports.
    Impossible samples (see the module) are refused and counted in ``refused``.
    """

    def __init__(self, horizon_s: float = 30.0):
        self.horizon_s = float(horizon_s)
        self._t: deque[float] = deque()
        self._poses: deque[NDArray[np.float64]] = deque()
        self.out_of_order = 0
        self.refused = 0
        self._refused_by_kind: dict[str, int] = {}
        self._refused_run: list[tuple[float, NDArray[np.float64]]] = []

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest(self) -> tuple[float, NDArray[np.float64]] | None:
        return (self._t[-1], self._poses[-1]) if self._t else None

    def clear(self) -> None:
        self._t.clear()
        self._poses.clear()

    def add(self, stamp: float, pose: NDArray[np.float64]) -> bool:
        """Store one pose; returns True when the history was cleared (time jumped back, odometry restarted)."""
        pose = np.asarray(pose, dtype=np.float64)
        if not (math.isfinite(stamp) and np.all(np.isfinite(pose))):
            self._refuse("not finite", f"odometry at {stamp} s is not finite ({pose.tolist()})")
            return False
        if max(abs(float(pose[0])), abs(float(pose[1]))) > MAX_ODOM_COORDINATE_M:
            self._refuse(
                "too far", f"odometry at {stamp:.3f} s is more than {MAX_ODOM_COORDINATE_M:g} m from its origin"
            )
            return False
        restarted = False
        if self._t and stamp > self._t[-1] and not _jump_is_plausible(self._t[-1], self._poses[-1], stamp, pose):
            if not self._confirms_a_restart(stamp, pose):
                step = math.hypot(float(pose[0] - self._poses[-1][0]), float(pose[1] - self._poses[-1][1]))
                self._refuse(
                    "too fast",
                    f"odometry jumped {step:.3g} m in {stamp - self._t[-1]:.3g} s at {stamp:.3f} s "
                    f"(faster than {MAX_ODOM_SPEED_M_S:g} m/s)",
                )
                return False
            log.warning("odometry restarted at %.3f s (%d consistent samples elsewhere)", stamp, ODOM_RESET_SAMPLES)
            self.clear()
            for t, earlier in self._refused_run[:-1]:
                self._t.append(t)
                self._poses.append(earlier)
            restarted = True
        self._refused_run.clear()
        if self._t and stamp <= self._t[-1]:
            if stamp < self._t[-1] - TIME_JUMP_BACK_S:
                log.warning("odometry time jumped back %.2f s: clearing the odometry history", self._t[-1] - stamp)
                self.clear()
                restarted = True
            else:
                self.out_of_order += 1
                if self.out_of_order == 1:
                    log.warning("odometry at %.3f s is not newer than %.3f s: ignored", stamp, self._t[-1])
                return False
        self.out_of_order = 0
        self._t.append(float(stamp))
        self._poses.append(np.asarray(pose, dtype=np.float64).copy())
        while len(self._t) > 2 and self._t[0] < stamp - self.horizon_s:
            self._t.popleft()
            self._poses.popleft()
        return restarted

    def _refuse(self, kind: str, reason: str) -> None:
        """Count a refused sample; warn on the 1st, 10th, 100th and every 1000th of each kind."""
        self.refused += 1
        n = self._refused_by_kind[kind] = self._refused_by_kind.get(kind, 0) + 1
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning("%s: ignored (%d odometry samples %s so far)", reason, n, kind)

    def _confirms_a_restart(self, stamp: float, pose: NDArray[np.float64]) -> bool:
        """Whether ``pose`` completes :data:`ODOM_RESET_SAMPLES` consistent refused samples in a row."""
        run = self._refused_run
        if run and not _jump_is_plausible(run[-1][0], run[-1][1], stamp, pose):
            run.clear()
        run.append((float(stamp), pose.copy()))
        return len(run) >= ODOM_RESET_SAMPLES

    def at(self, stamp: float, tolerance_s: float = 0.0) -> NDArray[np.float64] | None:
        """The pose at ``stamp``: interpolated between its neighbours (translation linearly, the
        relative motion on SE(2)); the newest pose if ``stamp`` is at most ``tolerance_s`` past it;
        None when ``stamp`` lies outside the history or is not a number."""
        if not self._t or not math.isfinite(stamp):
            return None
        t = self._t
        if stamp >= t[-1]:
            return self._poses[-1].copy() if stamp - t[-1] <= tolerance_s else None
        if stamp < t[0]:
            return self._poses[0].copy() if t[0] - stamp <= 1e-9 else None
        i = bisect.bisect_right(t, stamp)
        t0, t1 = t[i - 1], t[i]
        p0, p1 = self._poses[i - 1], self._poses[i]
        f = 0.0 if t1 <= t0 else (stamp - t0) / (t1 - t0)
        return se2_compose(p0, f * se2_relative(p0, p1))
