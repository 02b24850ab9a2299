"""Feeding a simulated drive (tests/filter/world.py) into the live core as timed streams."""

from __future__ import annotations

import math

from tests.filter import world
from vlmgloc.geometry import se2_compose

SCAN_DT = 0.2


def feed(live, drive, start=0, stop=None, t0=0.0, semantics=True):
    """Odometry at twice the scan rate (the midpoints interpolated), a scan per frame, semantics as images arrive."""
    out = []
    stop = len(drive.gt) if stop is None else stop
    for i in range(start, stop):
        t = t0 + i * SCAN_DT
        if i > start:
            mid = se2_compose(drive.odom[i - 1], 0.5 * world.se2_relative(drive.odom[i - 1], drive.odom[i]))
            live.on_odometry(t - SCAN_DT / 2, mid)
        live.on_odometry(t, drive.odom[i])
        if semantics and drive.observations[i] is not None:
            live.on_observation(t, drive.observations[i])
        out.append(live.on_scan(t, drive.scans[i]))
    return out


def position_error(pose, truth):
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1])
