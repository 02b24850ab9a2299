"""KLD-adaptive sample size (Fox 2001, "KLD-sampling: adaptive particle filters")."""

from __future__ import annotations

import functools
import math
from statistics import NormalDist

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import ParticleFilterConfig
from vlmgloc.filter.hashing import EMPTY, key_slot, table_bits

__all__ = ["kld_bound", "occupied_bins", "kld_sample_size", "upper_normal_quantile"]


@functools.lru_cache(maxsize=64)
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


@numba.njit(cache=True, nogil=True)
def _count_bins(
    poses: NDArray[np.float64], bin_xy_m: float, bin_theta_rad: float
) -> int:  # pragma: no cover - compiled
    """Distinct (x, y, theta) bins, counted in an open-addressing hash set of packed bin keys."""
    n = poses.shape[0]
    if n == 0:
        return 0
    ix = np.empty(n, dtype=np.int64)
    iy = np.empty(n, dtype=np.int64)
    for i in range(n):
        ix[i] = np.int64(math.floor(poses[i, 0] / bin_xy_m))
        iy[i] = np.int64(math.floor(poses[i, 1] / bin_xy_m))
    x_min = np.min(ix)
    y_min = np.min(iy)
    bits = table_bits(n)
    table = np.full(1 << bits, EMPTY, dtype=np.int64)
    count = 0
    for i in range(n):
        it = np.int64(math.floor((poses[i, 2] % (2.0 * math.pi)) / bin_theta_rad))
        # offsets keep indices non-negative; 2^21 bins per axis is ample
        key = ((ix[i] - x_min) << 42) | ((iy[i] - y_min) << 21) | it
        slot = key_slot(table, key, bits)
        if table[slot] == EMPTY:
            table[slot] = key
            count += 1
    return count


def occupied_bins(poses: NDArray[np.float64], bin_xy_m: float, bin_theta_rad: float) -> int:
    """Number of distinct (x, y, theta) histogram bins the poses fall into."""
    return int(_count_bins(np.ascontiguousarray(poses, dtype=np.float64), float(bin_xy_m), float(bin_theta_rad)))


def kld_sample_size(poses: NDArray[np.float64], config: ParticleFilterConfig) -> int:
    """The KLD bound for the bins the poses occupy, clamped to [min_particles, max_particles]."""
    k = occupied_bins(poses, config.kld_bin_xy_m, config.kld_bin_theta_rad)
    n = kld_bound(k, config.kld_epsilon, config.kld_delta)
    return int(min(max(n, config.min_particles), config.max_particles))
