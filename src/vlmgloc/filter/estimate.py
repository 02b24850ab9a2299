"""The dominant-mode pose estimate (Appendix C): weighted DBSCAN over high-weight particles.

Features are ``(x, y, s cos theta, s sin theta)`` (``s = heading_scale_m``), so heading distance is a
chord on a circle of radius ``s`` and wraps correctly. Steps:

1. keep the heaviest particles that carry ``top_weight_fraction`` of the weight;
2. pool them into voxels of ``eps / 4`` in x and y and ``2 pi / 24`` in heading (weighted feature
   centroids): a converged cloud becomes a few dozen weighted points, so DBSCAN costs microseconds;
   with more voxels than ``max_cluster_points`` the heaviest voxels are thinned by a regular stride
   (deterministic, no random draws);
3. weighted DBSCAN on the voxel centroids: a point is a core point when the weight inside its
   ``eps`` ball reaches ``dbscan_min_weight`` of the clustered weight;
4. the heaviest cluster's member *particles* give the pose (weighted mean, circular mean heading),
   its spread (weighted RMS distance from that mean) and its weight share.

Pooling moves points by at most half a voxel diagonal (0.18 m and 7.5 degrees at eps = 1 m), small
against eps, so the clusters are those of DBSCAN on the particles up to that tolerance.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import EstimateConfig
from vlmgloc.filter.types import Estimate

__all__ = ["weighted_dbscan", "dominant_mode", "ModeSummary", "estimate_from_particles"]


@numba.njit(cache=True, fastmath=True, nogil=True)
def _dbscan_kernel(
    features: NDArray[np.float64], weights: NDArray[np.float64], eps: float, min_weight: float
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    n = features.shape[0]
    d = features.shape[1]
    eps2 = eps * eps
    ball = np.zeros(n, dtype=np.float64)
    for i in range(n):
        acc = weights[i]
        for j in range(i + 1, n):
            dist2 = 0.0
            for k in range(d):
                diff = features[i, k] - features[j, k]
                dist2 += diff * diff
            if dist2 <= eps2:
                acc += weights[j]
                ball[j] += weights[i]
        ball[i] += acc
    labels = np.full(n, -1, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    cluster = 0
    for i in range(n):
        if labels[i] != -1 or ball[i] < min_weight:
            continue
        labels[i] = cluster
        top = 0
        stack[top] = i
        top += 1
        while top > 0:
            top -= 1
            p = stack[top]
            for j in range(n):
                if labels[j] != -1:
                    continue
                dist2 = 0.0
                for k in range(d):
                    diff = features[p, k] - features[j, k]
                    dist2 += diff * diff
                if dist2 <= eps2:
                    labels[j] = cluster
                    if ball[j] >= min_weight:
                        stack[top] = j
                        top += 1
        cluster += 1
    return labels


def weighted_dbscan(
    features: NDArray[np.float64], weights: NDArray[np.float64], eps: float, min_weight: float
) -> NDArray[np.int64]:
    """DBSCAN labels (-1 noise) where core points need ``min_weight`` of weight within ``eps``
    (the point itself included); border points join the first cluster that reaches them."""
    return _dbscan_kernel(
        np.ascontiguousarray(features, dtype=np.float64),
        np.ascontiguousarray(weights, dtype=np.float64),
        float(eps),
        float(min_weight),
    )


class ModeSummary:
    """The dominant mode: weighted mean pose, weighted RMS spread, weight share, member count."""

    __slots__ = ("pose", "spread_m", "weight", "members")

    def __init__(self, pose: NDArray[np.float64], spread_m: float, weight: float, members: int):
        self.pose = pose
        self.spread_m = spread_m
        self.weight = weight
        self.members = members


_HEADING_BINS = 24
_VOXEL_FRACTION_OF_EPS = 0.25


@numba.njit(cache=True, nogil=True)
def _voxel_keys(
    poses: NDArray[np.float64], cell_xy: float, cell_theta: float
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    n = poses.shape[0]
    x_min = np.min(poses[:, 0])
    y_min = np.min(poses[:, 1])
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        ix = np.int64((poses[i, 0] - x_min) / cell_xy)
        iy = np.int64((poses[i, 1] - y_min) / cell_xy)
        it = np.int64((poses[i, 2] % (2.0 * math.pi)) / cell_theta)
        keys[i] = (ix << 40) | (iy << 16) | it
    return keys


@numba.njit(cache=True, fastmath=True, nogil=True)
def _pool_sorted(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    keys: NDArray[np.int64],
    order: NDArray[np.int64],
    scale: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:  # pragma: no cover - compiled
    """Per-voxel weighted feature centroid and weight (voxels in key order), and each particle's voxel."""
    n = poses.shape[0]
    group = np.empty(n, dtype=np.int64)
    features = np.zeros((n, 4), dtype=np.float64)
    weight = np.zeros(n, dtype=np.float64)
    g = -1
    last = -1
    for r in range(n):
        i = order[r]
        if r == 0 or keys[i] != last:
            g += 1
            last = keys[i]
        group[i] = g
        wi = weights[i]
        weight[g] += wi
        features[g, 0] += wi * poses[i, 0]
        features[g, 1] += wi * poses[i, 1]
        features[g, 2] += wi * scale * math.cos(poses[i, 2])
        features[g, 3] += wi * scale * math.sin(poses[i, 2])
    m = g + 1
    for k in range(m):
        if weight[k] > 0.0:
            for c in range(4):
                features[k, c] /= weight[k]
    return features[:m], weight[:m], group


def _pool_voxels(
    poses: NDArray[np.float64], weights: NDArray[np.float64], cell_xy: float, cell_theta: float, scale: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Group particles by (x, y, heading) voxel (numpy's introsort copes with the many equal keys
    of a converged cloud, which numba's quicksort does not)."""
    keys = _voxel_keys(poses, cell_xy, cell_theta)
    return _pool_sorted(poses, weights, keys, np.argsort(keys), scale)


@numba.njit(cache=True, nogil=True)
def _heavy_count(sorted_weights: NDArray[np.float64], fraction: float) -> int:  # pragma: no cover - compiled
    """How many of the weights (sorted descending) carry ``fraction`` of the total, ties included."""
    total = 0.0
    for v in sorted_weights:
        total += v
    acc = 0.0
    n = sorted_weights.shape[0]
    keep = n
    for i in range(n):
        acc += sorted_weights[i]
        if acc >= fraction * total:
            keep = i + 1
            break
    while keep < n and sorted_weights[keep] == sorted_weights[keep - 1]:
        keep += 1
    return keep


def _heavy_particles(weights: NDArray[np.float64], fraction: float) -> NDArray[np.int64]:
    """Indices of the heaviest particles carrying ``fraction`` of the weight (equal weights all stay,
    so the chosen set does not depend on how the sort orders ties)."""
    order = np.argsort(weights)[::-1]
    return order[: _heavy_count(weights[order], fraction)]


@numba.njit(cache=True, fastmath=True, nogil=True)
def _mode_stats(
    poses: NDArray[np.float64], weights: NDArray[np.float64], group: NDArray[np.int64], voxel_in_mode: NDArray[np.bool_]
) -> tuple[float, float, float, float, float, int]:  # pragma: no cover - compiled
    """Weighted mean (circular heading), weighted RMS xy spread, weight and size of the mode's particles."""
    wsum = 0.0
    sx = 0.0
    sy = 0.0
    sc = 0.0
    ss = 0.0
    count = 0
    for i in range(poses.shape[0]):
        if voxel_in_mode[group[i]]:
            wi = weights[i]
            wsum += wi
            sx += wi * poses[i, 0]
            sy += wi * poses[i, 1]
            sc += wi * math.cos(poses[i, 2])
            ss += wi * math.sin(poses[i, 2])
            count += 1
    mx = sx / wsum
    my = sy / wsum
    acc = 0.0
    for i in range(poses.shape[0]):
        if voxel_in_mode[group[i]]:
            dx = poses[i, 0] - mx
            dy = poses[i, 1] - my
            acc += weights[i] * (dx * dx + dy * dy)
    return mx, my, math.atan2(ss, sc), math.sqrt(acc / wsum), wsum, count


def dominant_mode(
    poses: NDArray[np.float64], weights: NDArray[np.float64], config: EstimateConfig
) -> ModeSummary | None:
    """The heaviest DBSCAN cluster of the high-weight particles, or None when every point is noise.

    Its ``weight`` is the summed normalized weight of its member particles (a share of all weight).
    """
    total = float(np.sum(weights))
    if not total > 0.0:
        return None
    chosen = _heavy_particles(weights, config.top_weight_fraction)
    p = np.ascontiguousarray(poses[chosen])
    w = weights[chosen] / total
    cell_xy = _VOXEL_FRACTION_OF_EPS * config.dbscan_eps
    features, voxel_weight, group = _pool_voxels(p, w, cell_xy, 2.0 * math.pi / _HEADING_BINS, config.heading_scale_m)
    n_voxels = len(voxel_weight)
    clustered = np.arange(n_voxels)
    if n_voxels > config.max_cluster_points:
        by_weight = np.argsort(-voxel_weight, kind="stable")
        clustered = by_weight[np.linspace(0, n_voxels - 1, config.max_cluster_points).astype(np.int64)]
    cw = voxel_weight[clustered]
    labels = weighted_dbscan(features[clustered], cw / cw.sum(), config.dbscan_eps, config.dbscan_min_weight)
    if labels.max() < 0:
        return None
    member = labels >= 0
    best = int(np.argmax(np.bincount(labels[member], weights=cw[member])))
    voxel_in_mode = np.zeros(n_voxels, dtype=np.bool_)
    voxel_in_mode[clustered[labels == best]] = True
    mx, my, heading, spread, mode_weight, count = _mode_stats(p, w, group, voxel_in_mode)
    return ModeSummary(np.array([mx, my, heading]), spread, mode_weight, count)


def estimate_from_particles(
    poses: NDArray[np.float64], weights: NDArray[np.float64], config: EstimateConfig
) -> Estimate:
    """The :class:`Estimate` of a weighted particle set (pose None until a mode holds ``min_mode_weight``)."""
    mode = dominant_mode(poses, weights, config)
    n = len(poses)
    if mode is None or mode.weight < config.min_mode_weight:
        return Estimate(None, math.inf, False, n, 0.0 if mode is None else mode.weight)
    return Estimate(mode.pose, mode.spread_m, mode.spread_m < config.converged_spread_m, n, mode.weight)
