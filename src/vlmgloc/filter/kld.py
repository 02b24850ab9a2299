"""KLD-adaptive sample size (Fox 2001, "KLD-sampling: adaptive particle filters")."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import ParticleFilterConfig

__all__ = ["kld_bound", "occupied_bins", "kld_sample_size", "upper_normal_quantile"]


def upper_normal_quantile(delta: float) -> float:
    """``z_{1-delta}``: the standard normal quantile with ``delta`` probability above it.

    ``delta = 0.01`` gives 2.3263. (Nav2's ``pf_z`` is passed 0.99 where this value belongs.)
    """
    return NormalDist().inv_cdf(1.0 - delta)


def kld_bound(k: int, epsilon: float, delta: float) -> int:
    """Particles needed so the KL divergence to the true posterior stays below ``epsilon`` with
    probability ``1 - delta`` when the posterior occupies ``k`` histogram bins (Wilson-Hilferty):

    ``n = (k-1)/(2 eps) * (1 - 2/(9(k-1)) + sqrt(2/(9(k-1))) z)^3``, rounded up; 1 bin needs 1.
    """
    if k <= 1:
        return 1
    a = 2.0 / (9.0 * (k - 1))
    z = upper_normal_quantile(delta)
    return int(math.ceil((k - 1) / (2.0 * epsilon) * (1.0 - a + math.sqrt(a) * z) ** 3))


def occupied_bins(poses: NDArray[np.float64], bin_xy_m: float, bin_theta_rad: float) -> int:
    """Number of distinct (x, y, theta) histogram bins the poses fall into."""
    ix = np.floor(poses[:, 0] / bin_xy_m).astype(np.int64)
    iy = np.floor(poses[:, 1] / bin_xy_m).astype(np.int64)
    it = np.floor(np.mod(poses[:, 2], 2.0 * np.pi) / bin_theta_rad).astype(np.int64)
    # Cantor-free packing: offsets keep indices non-negative, 2^21 bins per axis is ample.
    key = ((ix - ix.min()) << 42) | ((iy - iy.min()) << 21) | it
    key.sort()
    return int(1 + np.count_nonzero(key[1:] != key[:-1])) if len(key) else 0


def kld_sample_size(poses: NDArray[np.float64], config: ParticleFilterConfig) -> int:
    """The KLD bound for the bins the poses occupy, clamped to [min_particles, max_particles]."""
    k = occupied_bins(poses, config.kld_bin_xy_m, config.kld_bin_theta_rad)
    n = kld_bound(k, config.kld_epsilon, config.kld_delta)
    return int(min(max(n, config.min_particles), config.max_particles))
