"""A particle set: (N, 3) poses with (N,) log weights, and the weight arithmetic done in log space."""

from __future__ import annotations

from dataclasses import dataclass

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


def _weighted_median(values: NDArray[np.float64], weights: NDArray[np.float64]) -> float:
    order = np.argsort(values)
    cdf = np.cumsum(weights[order])
    return float(values[order[min(int(np.searchsorted(cdf, 0.5 * cdf[-1])), len(values) - 1)]])


def weighted_median_spread(poses: NDArray[np.float64], weights: NDArray[np.float64]) -> float:
    """The paper's spread sigma_t: median distance of particles from the cloud's spatial median.

    The spatial median is coordinate-wise; both medians are weighted (equal to the paper's
    unweighted formula right after resampling, and not fooled by dead particles before it).
    """
    mx = _weighted_median(poses[:, 0], weights)
    my = _weighted_median(poses[:, 1], weights)
    dist = np.hypot(poses[:, 0] - mx, poses[:, 1] - my)
    return _weighted_median(dist, weights)


@dataclass
class ParticleSet:
    """Poses ``(N, 3)`` and log weights ``(N,)`` (normalized after every update)."""

    poses: NDArray[np.float64]
    log_weights: NDArray[np.float64]

    @classmethod
    def uniform_weights(cls, poses: NDArray[np.float64]) -> "ParticleSet":
        n = len(poses)
        return cls(np.ascontiguousarray(poses, dtype=np.float64), np.full(n, -np.log(n)))

    def __len__(self) -> int:
        return len(self.poses)

    def add_log_likelihood(self, log_likelihood: NDArray[np.float64]) -> None:
        """Multiply the weights by a likelihood given in log space, then renormalize."""
        self.log_weights = log_normalize(self.log_weights + log_likelihood)

    def weights(self) -> NDArray[np.float64]:
        return normalized_weights(self.log_weights)
