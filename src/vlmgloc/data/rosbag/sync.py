"""Time alignment of bag streams: pose interpolation, nearest-stamp matching and gap detection (pure numpy)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.geometry import angle_diff, wrap_angle

__all__ = ["interpolate_poses", "nearest_within", "find_gaps"]


def interpolate_poses(
    t_source: ArrayLike, poses: ArrayLike, t_query: ArrayLike, tolerance_s: float, max_gap_s: float = math.inf
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """SE(2) poses at ``t_query`` by linear interpolation (shortest way round for the angle).

    A query within ``tolerance_s`` outside the source's span takes the end pose; further out, or
    inside a source gap longer than ``max_gap_s``, it is invalid (``valid`` False, pose NaN).
    """
    ts = np.asarray(t_source, dtype=np.float64)
    ps = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    tq = np.asarray(t_query, dtype=np.float64)
    out = np.full((len(tq), 3), np.nan)
    if len(ts) == 0:
        return out, np.zeros(len(tq), dtype=bool)
    hi = np.clip(np.searchsorted(ts, tq, side="left"), 1, max(len(ts) - 1, 1))
    lo = hi - 1
    if len(ts) == 1:
        lo = hi = np.zeros(len(tq), dtype=np.int64)
    span = ts[hi] - ts[lo]
    frac = np.where(span > 0, (tq - ts[lo]) / np.where(span > 0, span, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    xy = ps[lo, :2] + frac[:, None] * (ps[hi, :2] - ps[lo, :2])
    theta = wrap_angle(ps[lo, 2] + frac * angle_diff(ps[hi, 2], ps[lo, 2]))
    inside = (tq >= ts[0] - tolerance_s) & (tq <= ts[-1] + tolerance_s)
    bridged = (tq < ts[0]) | (tq > ts[-1]) | (span <= max_gap_s)
    valid = inside & bridged
    out[valid] = np.column_stack([xy, theta])[valid]
    return out, valid


def nearest_within(t_source: ArrayLike, t_query: ArrayLike, tolerance_s: float) -> NDArray[np.int64]:
    """Index of the nearest source time for each query, or -1 when none is within ``tolerance_s``."""
    ts = np.asarray(t_source, dtype=np.float64)
    tq = np.asarray(t_query, dtype=np.float64)
    if len(ts) == 0:
        return np.full(len(tq), -1, dtype=np.int64)
    right = np.clip(np.searchsorted(ts, tq), 0, len(ts) - 1)
    left = np.clip(right - 1, 0, len(ts) - 1)
    pick = np.where(np.abs(ts[left] - tq) <= np.abs(ts[right] - tq), left, right)
    return np.where(np.abs(ts[pick] - tq) <= tolerance_s, pick, -1).astype(np.int64)


def find_gaps(t: NDArray[np.float64], max_gap_s: float) -> list[tuple[float, float]]:
    if len(t) < 2:
        return []
    dt = np.diff(t)
    where = np.nonzero(dt > max_gap_s)[0]
    return [(float(t[i]), float(dt[i])) for i in where]
