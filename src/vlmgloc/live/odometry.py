"""A bounded, time-ordered odometry history with SE(2) interpolation at any stamp inside it."""

from __future__ import annotations

import bisect
import logging
from collections import deque

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import se2_compose, se2_relative

__all__ = ["OdometryBuffer"]

log = logging.getLogger(__name__)

TIME_JUMP_BACK_S = 1.0
"""An odometry stamp this far before the newest one means time restarted (a bag loop, a sim reset)."""


class OdometryBuffer:
    """Odometry poses by stamp; :meth:`at` interpolates, :meth:`add` keeps ``horizon_s`` of history.

    A stamp older than the newest one is ignored (logged once per burst); one more than
    :data:`TIME_JUMP_BACK_S` older clears the history (time restarted), which :meth:`add` reports.
    """

    def __init__(self, horizon_s: float = 30.0):
        self.horizon_s = float(horizon_s)
        self._t: deque[float] = deque()
        self._poses: deque[NDArray[np.float64]] = deque()
        self.out_of_order = 0

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest(self) -> tuple[float, NDArray[np.float64]] | None:
        return (self._t[-1], self._poses[-1]) if self._t else None

    def clear(self) -> None:
        self._t.clear()
        self._poses.clear()

    def add(self, stamp: float, pose: NDArray[np.float64]) -> bool:
        """Store one pose; returns True when the history was cleared because time jumped back."""
        restarted = False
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

    def at(self, stamp: float, tolerance_s: float = 0.0) -> NDArray[np.float64] | None:
        """The pose at ``stamp``: interpolated between its neighbours (translation linearly, the
        relative motion on SE(2)); the newest pose if ``stamp`` is at most ``tolerance_s`` past it;
        None when ``stamp`` lies outside the history."""
        if not self._t:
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
