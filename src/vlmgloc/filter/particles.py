"""A particle set: (N, 3) poses with (N,) log weights, and the weight arithmetic done in log space."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["ParticleSet", "log_normalize", "normalized_weights", "effective_sample_size", "weighted_median_spread"]


@numba.njit(cache=True, nogil=True)
def _normalized(
    log_weights: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:  # pragma: no cover
    """(log weights shifted so that ``sum(exp(w)) == 1``, the linear weights) in one pass of logsumexp;
    uniform when the largest log weight is not finite (all -inf, or an inf or NaN anywhere)."""
    n = log_weights.shape[0]
    top = -np.inf
    for v in log_weights:
        if np.isnan(v):
            top = v
            break
        top = max(top, v)
    if not np.isfinite(top):
        return np.full(n, -np.log(n)), np.full(n, 1.0 / n)
    weights = np.empty(n)
    total = 0.0
    for i in range(n):
        weights[i] = np.exp(log_weights[i] - top)
        total += weights[i]
    shift = top + np.log(total)
    out = np.empty(n)
    for i in range(n):
        out[i] = log_weights[i] - shift
        weights[i] /= total
    return out, weights


@numba.njit(cache=True, nogil=True)
def _add_normalized(
    log_weights: NDArray[np.float64], log_likelihood: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:  # pragma: no cover - compiled
    return _normalized(log_weights + log_likelihood)


def log_normalize(log_weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shift log weights so that ``sum(exp(w)) == 1`` (logsumexp; all -inf gives uniform weights)."""
    return _normalized(np.ascontiguousarray(log_weights, dtype=np.float64))[0]


def normalized_weights(log_weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Linear weights summing to one."""
    return _normalized(np.ascontiguousarray(log_weights, dtype=np.float64))[1]


def effective_sample_size(weights: NDArray[np.float64]) -> float:
    """Kish's ESS ``1 / sum(w^2)`` of normalized linear weights."""
    return float(1.0 / np.dot(weights, weights))


@numba.njit(cache=True, nogil=True)
def _median_spread(poses: NDArray[np.float64]) -> float:  # pragma: no cover - compiled
    mx = np.median(poses[:, 0])
    my = np.median(poses[:, 1])
    return np.median(np.hypot(poses[:, 0] - mx, poses[:, 1] - my))


def _weighted_median(values: NDArray[np.float64], weights: NDArray[np.float64]) -> float:
    order = np.argsort(values)
    cdf = np.cumsum(weights[order])
    return float(values[order[min(int(np.searchsorted(cdf, 0.5 * cdf[-1])), len(values) - 1)]])


def weighted_median_spread(poses: NDArray[np.float64], weights: NDArray[np.float64] | None = None) -> float:
    """The paper's spread sigma_t: median distance of particles from the cloud's spatial median.

    The spatial median is coordinate-wise. Without ``weights`` (the paper's formula, and what the
    filters use: they resample whenever the weights degenerate) both medians are plain medians
    (O(N) selection); with weights, weighted medians.
    """
    if weights is None:
        return float(_median_spread(np.ascontiguousarray(poses, dtype=np.float64)))
    mx = _weighted_median(poses[:, 0], weights)
    my = _weighted_median(poses[:, 1], weights)
    dist = np.hypot(poses[:, 0] - mx, poses[:, 1] - my)
    return _weighted_median(dist, weights)


class ParticleSet:
    """Poses ``(N, 3)`` and log weights ``(N,)`` (normalized after every update).

    The linear weights are computed on demand and cached until the log weights change.
    """

    def __init__(self, poses: NDArray[np.float64], log_weights: NDArray[np.float64]):
        self.poses = poses
        self.log_weights = log_weights

    @classmethod
    def uniform_weights(cls, poses: NDArray[np.float64]) -> ParticleSet:
        n = len(poses)
        return cls(np.ascontiguousarray(poses, dtype=np.float64), np.full(n, -np.log(n)))

    @property
    def log_weights(self) -> NDArray[np.float64]:
        return self._log_weights

    @log_weights.setter
    def log_weights(self, value: NDArray[np.float64]) -> None:
        self._log_weights = value
        self._weights: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return len(self.poses)

    def add_log_likelihood(self, log_likelihood: NDArray[np.float64]) -> None:
        """Multiply the weights by a likelihood given in log space, then renormalize (one compiled
        call, which also leaves the linear weights cached)."""
        log_weights, weights = _add_normalized(
            self._log_weights, np.ascontiguousarray(log_likelihood, dtype=np.float64)
        )
        self.log_weights = log_weights
        self._weights = weights

    def weights(self) -> NDArray[np.float64]:
        if self._weights is None:
            self._weights = normalized_weights(self._log_weights)
        return self._weights
