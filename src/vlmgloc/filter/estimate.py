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

This runs at every filter step, where the cost is mostly per call: steps 1-4 are one compiled call
after numpy's sort of the weights. Voxels are found by hashing their keys and numbered in particle
order (ties in the thinning's weight ranking fall in that order); DBSCAN finds neighbours in an
``eps`` grid of the (x, y) features, so a spread-out cloud costs O(n), not O(n^2).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import EstimateConfig
from vlmgloc.filter.covariance import mode_covariance
from vlmgloc.filter.hashing import EMPTY, key_slot, table_bits
from vlmgloc.filter.types import Estimate

__all__ = ["weighted_dbscan", "dominant_mode", "ModeSummary", "estimate_from_particles", "publishable"]


@numba.njit(cache=True, nogil=True)
def _grid_buckets(
    features: NDArray[np.float64], eps: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], int]:  # pragma: no cover - compiled
    """Points hashed by their ``eps`` grid cell in (x, y): each point's cell, the points grouped by
    bucket (a counting sort, stable) and each bucket's start. A point's neighbours within eps lie
    in the 3 x 3 cells around its own, since the (x, y) distance never exceeds the full one."""
    n = features.shape[0]
    x_min = np.min(features[:, 0])
    y_min = np.min(features[:, 1])
    size = 1
    while size < 2 * n:
        size *= 2
    cell = np.empty((n, 2), dtype=np.int64)
    bucket = np.empty(n, dtype=np.int64)
    starts = np.zeros(size + 1, dtype=np.int64)
    for i in range(n):
        cell[i, 0] = np.int64((features[i, 0] - x_min) / eps)
        cell[i, 1] = np.int64((features[i, 1] - y_min) / eps)
        bucket[i] = _bucket_of(cell[i, 0], cell[i, 1], size)
        starts[bucket[i] + 1] += 1
    for b in range(size):
        starts[b + 1] += starts[b]
    fill = starts[:-1].copy()
    members = np.empty(n, dtype=np.int64)
    for i in range(n):
        members[fill[bucket[i]]] = i
        fill[bucket[i]] += 1
    return cell, members, starts, size


@numba.njit(cache=True, nogil=True)
def _bucket_of(cx: int, cy: int, size: int) -> int:  # pragma: no cover - compiled
    return ((cx * 73856093) ^ (cy * 19349663)) & (size - 1)


@numba.njit(cache=True, nogil=True)
def _dense_dbscan(
    features: NDArray[np.float64], weights: NDArray[np.float64], eps2: float, min_weight: float
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    """The same DBSCAN without the grid, for points that all lie in one 3 x 3 block of its cells."""
    n = features.shape[0]
    d = features.shape[1]
    ball = weights.copy()
    for i in range(n):
        for j in range(i + 1, n):
            dist2 = 0.0
            for k in range(d):
                diff = features[i, k] - features[j, k]
                dist2 += diff * diff
            if dist2 <= eps2:
                ball[i] += weights[j]
                ball[j] += weights[i]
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


@numba.njit(cache=True, nogil=True)
def _dbscan_kernel(
    features: NDArray[np.float64], weights: NDArray[np.float64], eps: float, min_weight: float
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    """Neighbours are looked up in the 3 x 3 grid cells around a point's own, and only among points
    of the cell being visited (cells that share a bucket are not visited twice)."""
    n = features.shape[0]
    d = features.shape[1]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    eps2 = eps * eps
    cell, members, starts, size = _grid_buckets(features, eps)
    if np.max(cell) <= 2:  # all in 3 x 3 cells: every point is a candidate neighbour of every other
        return _dense_dbscan(features, weights, eps2, min_weight)
    ball = weights.copy()  # weight within eps, each pair measured once
    for i in range(n):
        for gx in range(cell[i, 0] - 1, cell[i, 0] + 2):
            for gy in range(cell[i, 1] - 1, cell[i, 1] + 2):
                b = _bucket_of(gx, gy, size)
                for r in range(starts[b], starts[b + 1]):
                    j = members[r]
                    if j <= i or cell[j, 0] != gx or cell[j, 1] != gy:
                        continue
                    dist2 = 0.0
                    for k in range(d):
                        diff = features[i, k] - features[j, k]
                        dist2 += diff * diff
                    if dist2 <= eps2:
                        ball[i] += weights[j]
                        ball[j] += weights[i]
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
            for gx in range(cell[p, 0] - 1, cell[p, 0] + 2):
                for gy in range(cell[p, 1] - 1, cell[p, 1] + 2):
                    b = _bucket_of(gx, gy, size)
                    for r in range(starts[b], starts[b + 1]):
                        j = members[r]
                        if labels[j] != -1 or cell[j, 0] != gx or cell[j, 1] != gy:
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
    """The dominant mode: weighted mean pose, weighted RMS spread, weight share, member count, and the
    competing modes (the other DBSCAN clusters) as rows ``(x, y, heading, weight share)``, heaviest first."""

    __slots__ = ("pose", "spread_m", "weight", "members", "competitors")

    def __init__(
        self,
        pose: NDArray[np.float64],
        spread_m: float,
        weight: float,
        members: int,
        competitors: NDArray[np.float64] | None = None,
    ):
        self.pose = pose
        self.spread_m = spread_m
        self.weight = weight
        self.members = members
        self.competitors = np.empty((0, 4)) if competitors is None else competitors

    @property
    def competing_weight(self) -> float:
        """Weight share of the heaviest competing mode (0 when the dominant mode is the only one)."""
        return float(self.competitors[0, 3]) if len(self.competitors) else 0.0


_HEADING_BINS = 24
_VOXEL_FRACTION_OF_EPS = 0.25


@numba.njit(cache=True, fastmath=True, nogil=True)
def _pool_heavy(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    threshold: float,
    total: float,
    cell_xy: float,
    cell_theta: float,
    scale: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:  # pragma: no cover - compiled
    """Step 2 for the particles of weight >= ``threshold``, without copying them: per-voxel weighted
    feature centroid and weight (a share of ``total``), and each particle's voxel (-1: not pooled).
    Voxels (anchored at the pooled particles' smallest x and y) are found in an open-addressing hash
    table of their keys, no sort, and numbered in particle order."""
    n = poses.shape[0]
    x_min = np.inf
    y_min = np.inf
    kept = 0
    for i in range(n):
        if weights[i] >= threshold:
            x_min = min(x_min, poses[i, 0])
            y_min = min(y_min, poses[i, 1])
            kept += 1
    bits = table_bits(kept)
    slot_key = np.full(1 << bits, EMPTY, dtype=np.int64)
    slot_group = np.empty(1 << bits, dtype=np.int64)
    group = np.full(n, -1, dtype=np.int64)
    features = np.zeros((kept, 4), dtype=np.float64)
    weight = np.zeros(kept, dtype=np.float64)
    m = 0
    for i in range(n):
        if weights[i] < threshold:
            continue
        ix = np.int64((poses[i, 0] - x_min) / cell_xy)
        iy = np.int64((poses[i, 1] - y_min) / cell_xy)
        it = np.int64((poses[i, 2] % (2.0 * math.pi)) / cell_theta)
        key = (ix << 40) | (iy << 16) | it
        slot = key_slot(slot_key, key, bits)
        if slot_key[slot] == EMPTY:
            slot_key[slot] = key
            slot_group[slot] = m
            m += 1
        g = slot_group[slot]
        group[i] = g
        wi = weights[i] / total
        weight[g] += wi
        features[g, 0] += wi * poses[i, 0]
        features[g, 1] += wi * poses[i, 1]
        features[g, 2] += wi * scale * math.cos(poses[i, 2])
        features[g, 3] += wi * scale * math.sin(poses[i, 2])
    for k in range(m):
        if weight[k] > 0.0:
            for c in range(4):
                features[k, c] /= weight[k]
    return features[:m], weight[:m], group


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


@numba.njit(cache=True, fastmath=True, nogil=True)
def _mode_stats(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    total: float,
    group: NDArray[np.int64],
    voxel_in_mode: NDArray[np.bool_],
) -> tuple[float, float, float, float, float, int]:  # pragma: no cover - compiled
    """Weighted mean (circular heading), weighted RMS xy spread, weight (a share of ``total``) and
    size of the mode's particles."""
    wsum = 0.0
    sx = 0.0
    sy = 0.0
    sc = 0.0
    ss = 0.0
    count = 0
    for i in range(poses.shape[0]):
        if group[i] >= 0 and voxel_in_mode[group[i]]:
            wi = weights[i] / total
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
        if group[i] >= 0 and voxel_in_mode[group[i]]:
            dx = poses[i, 0] - mx
            dy = poses[i, 1] - my
            acc += weights[i] / total * (dx * dx + dy * dy)
    return mx, my, math.atan2(ss, sc), math.sqrt(acc / wsum), wsum, count


@numba.njit(cache=True, nogil=True)
def _heaviest_cluster(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    total: float,
    group: NDArray[np.int64],
    features: NDArray[np.float64],
    voxel_weight: NDArray[np.float64],
    clustered: NDArray[np.int64],
    eps: float,
    min_weight: float,
) -> tuple[bool, tuple[float, float, float, float, float, int], NDArray[np.float64]]:  # pragma: no cover
    """Steps 3 and 4 on the ``clustered`` voxels: found, (x, y, heading, spread, weight, members) of
    the heaviest cluster, and the other clusters as rows (x, y, heading, weight), heaviest first.

    A cluster's centre comes from its voxels' weighted feature centroids, which is the weighted
    mean of its particles (circular mean for the heading) without another pass over them."""
    cw = voxel_weight[clustered]
    labels = _dbscan_kernel(np.ascontiguousarray(features[clustered]), cw / np.sum(cw), eps, min_weight)
    n_clusters = np.max(labels) + 1
    if n_clusters <= 0:
        return False, (0.0, 0.0, 0.0, math.inf, 0.0, 0), np.empty((0, 4))
    sums = np.zeros((n_clusters, 5), dtype=np.float64)  # weight, then weighted feature sums
    for i in range(labels.shape[0]):
        if labels[i] >= 0:
            sums[labels[i], 0] += cw[i]
            for c in range(4):
                sums[labels[i], c + 1] += cw[i] * features[clustered[i], c]
    best = np.argmax(sums[:, 0])
    voxel_in_mode = np.zeros(voxel_weight.shape[0], dtype=np.bool_)
    for i in range(labels.shape[0]):
        if labels[i] == best:
            voxel_in_mode[clustered[i]] = True
    others = np.empty((n_clusters - 1, 4), dtype=np.float64)
    k = 0
    for c in np.argsort(-sums[:, 0]):
        if c == best:
            continue
        others[k, 0] = sums[c, 1] / sums[c, 0]
        others[k, 1] = sums[c, 2] / sums[c, 0]
        others[k, 2] = math.atan2(sums[c, 4], sums[c, 3])
        others[k, 3] = sums[c, 0]
        k += 1
    return True, _mode_stats(poses, weights, total, group, voxel_in_mode), others


_NO_MODE, _MODE, _THIN_FIRST = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def _pooled_mode(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    ascending: NDArray[np.float64],
    fraction: float,
    cell_xy: float,
    cell_theta: float,
    scale: float,
    max_points: int,
    eps: float,
    min_weight: float,
) -> tuple[
    int,
    tuple[float, float, float, float, float, int],
    NDArray[np.float64],
    tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], float],
]:  # pragma: no cover - compiled
    """Steps 1-4 in one call when the voxels need no thinning (status ``_MODE`` or ``_NO_MODE``, and
    the mode's (x, y, heading, spread, weight, members)); otherwise ``_THIN_FIRST``. Either way the
    voxels (features, weights, each particle's voxel) and the total weight come back.

    Step 1 keeps every particle at least as heavy as the lightest of the heaviest ones that carry
    ``fraction`` of the weight (``ascending``: the weights sorted), so ties all stay and the kept
    set does not depend on how a sort orders them."""
    total = 0.0
    for v in weights:
        total += v
    none = (0.0, 0.0, 0.0, math.inf, 0.0, 0)
    no_others = np.empty((0, 4))
    if not total > 0.0:
        empty = (np.empty((0, 4)), np.empty(0), np.full(poses.shape[0], -1, dtype=np.int64), total)
        return _NO_MODE, none, no_others, empty
    descending = ascending[::-1]
    threshold = descending[_heavy_count(descending, fraction) - 1]
    features, voxel_weight, group = _pool_heavy(poses, weights, threshold, total, cell_xy, cell_theta, scale)
    pooled = (features, voxel_weight, group, total)
    if voxel_weight.shape[0] > max_points:
        return _THIN_FIRST, none, no_others, pooled
    found, mode, others = _heaviest_cluster(
        poses, weights, total, group, features, voxel_weight, np.arange(voxel_weight.shape[0]), eps, min_weight
    )
    return _MODE if found else _NO_MODE, mode, others, pooled


@numba.njit(cache=True, nogil=True)
def _thinned_cluster(
    poses: NDArray[np.float64],
    weights: NDArray[np.float64],
    total: float,
    group: NDArray[np.int64],
    features: NDArray[np.float64],
    voxel_weight: NDArray[np.float64],
    by_weight: NDArray[np.int64],
    max_points: int,
    eps: float,
    min_weight: float,
) -> tuple[bool, tuple[float, float, float, float, float, int], NDArray[np.float64]]:  # pragma: no cover
    """Steps 3 and 4 on ``max_points`` of the voxels ranked heaviest first (``by_weight``), picked by
    a regular stride over the ranking: ranks ``floor(i (V - 1) / (max_points - 1))``."""
    n_voxels = by_weight.shape[0]
    clustered = np.empty(max_points, dtype=np.int64)
    for i in range(max_points):
        clustered[i] = by_weight[(i * (n_voxels - 1)) // (max_points - 1)]
    return _heaviest_cluster(poses, weights, total, group, features, voxel_weight, clustered, eps, min_weight)


def dominant_mode(
    poses: NDArray[np.float64], weights: NDArray[np.float64], config: EstimateConfig
) -> ModeSummary | None:
    """The heaviest DBSCAN cluster of the high-weight particles, or None when every point is noise.

    Its ``weight`` is the summed normalized weight of its member particles (a share of all weight).
    A filter step's cost is mostly per call, so this is one compiled call after numpy's sort of the
    weights (several times faster than numba's), and two more when the voxels must be thinned.
    """
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    eps, min_weight = float(config.dbscan_eps), float(config.dbscan_min_weight)
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    status, mode, others, (features, voxel_weight, group, total) = _pooled_mode(
        poses,
        weights,
        np.sort(weights),
        float(config.top_weight_fraction),
        _VOXEL_FRACTION_OF_EPS * config.dbscan_eps,
        2.0 * math.pi / _HEADING_BINS,
        float(config.heading_scale_m),
        int(config.max_cluster_points),
        eps,
        min_weight,
    )
    if status == _THIN_FIRST:
        found, mode, others = _thinned_cluster(
            poses,
            weights,
            total,
            group,
            features,
            voxel_weight,
            np.argsort(-voxel_weight, kind="stable"),
            config.max_cluster_points,
            eps,
            min_weight,
        )
        status = _MODE if found else _NO_MODE
    if status == _NO_MODE:
        return None
    mx, my, heading, spread, mode_weight, count = mode
    return ModeSummary(np.array([mx, my, heading]), spread, mode_weight, count, others)


def estimate_from_particles(
    poses: NDArray[np.float64], weights: NDArray[np.float64], config: EstimateConfig
) -> Estimate:
    """The :class:`Estimate` of a weighted particle set (pose None until a mode holds ``min_mode_weight``).

    ``converged`` here is what one step's cloud can say: the mode is tight (``converged_spread_m``)
    and no competing mode holds more than ``max_competing_ratio`` of its weight. The localizer adds
    what needs a history (``vlmgloc.filter.confidence``). The covariance spans every mode that holds
    weight (:func:`vlmgloc.filter.covariance.mode_covariance`).
    """
    mode = dominant_mode(poses, weights, config)
    n = len(poses)
    if mode is None or mode.weight < config.min_mode_weight:
        return Estimate(None, math.inf, False, n, 0.0 if mode is None else mode.weight)
    competing = mode.competing_weight
    single = competing <= config.max_competing_ratio * mode.weight
    covariance = mode_covariance(
        poses,
        weights,
        mode.pose,
        config.dbscan_eps,
        mode.competitors[:, :3],
        config.covariance_floor_xy_m,
        config.covariance_floor_theta_rad,
    )
    return Estimate(
        mode.pose,
        mode.spread_m,
        single and mode.spread_m < config.converged_spread_m,
        n,
        mode.weight,
        covariance,
        competing,
    )


def publishable(estimate: Estimate, config: EstimateConfig) -> bool:
    """Whether ``estimate``'s pose may be published: it has one and its mode holds at least
    ``min_mode_lead`` times the weight of the heaviest competing mode (docs/localization.md,
    "Publishing a pose while searching"). The filter itself keeps using the pose (recovery watches the
    mode either way); only what a navigation stack is told changes. A converged estimate always passes
    (its competitor holds at most ``max_competing_ratio`` of its weight)."""
    return estimate.pose is not None and estimate.mode_weight >= config.min_mode_lead * estimate.competing_weight
