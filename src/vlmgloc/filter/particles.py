"""A particle set: (N, 3) poses with (N,) log weights, and the weight arithmetic done in log space."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["ParticleSet", "log_normalize", "normalized_weights", "effective_sample_size", "weighted_median_spread"]


def log_normalize(log_weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shift log weights so that ``sum(exp(w)) == 1`` (logsumexp; -inf stays -inf)."""
    top = np.max(log_weights)
    if not np.isfinite(top):
        return np.full_like(log_weights, -np.log(len(log_weights)))
    return log_weights - (top + np.log(np.sum(np.exp(log_weights - top))))


def normalized_weights(log_weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Linear weights summing to one."""
    top = np.max(log_weights)
    if not np.isfinite(top):
        return np.full(len(log_weights), 1.0 / len(log_weights))
    w = np.exp(log_weights - top)
    return w / np.sum(w)


def effective_sample_size(weights: NDArray[np.float64]) -> float:
    """Kish's ESS ``1 / sum(w^2)`` of normalized linear weights."""
    return float(1.0 / np.dot(weights, weights))


@numba.njit(cache=True, nogil=True)
def _median_spread(xy: NDArray[np.float64]) -> float:  # pragma: no cover - compiled
    mx = np.median(xy[:, 0])
    my = np.median(xy[:, 1])
    return np.median(np.hypot(xy[:, 0] - mx, xy[:, 1] - my))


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
        return float(_median_spread(np.ascontiguousarray(poses[:, :2])))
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
        """Multiply the weights by a likelihood given in log space, then renormalize."""
        self.log_weights = log_normalize(self._log_weights + log_likelihood)

    def weights(self) -> NDArray[np.float64]:
        if self._weights is None:
            self._weights = normalized_weights(self._log_weights)
        return self._weights
