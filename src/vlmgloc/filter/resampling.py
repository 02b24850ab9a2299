"""Low-variance (systematic) resampling: weights in, parent indices out."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["low_variance_resample"]


@numba.njit(cache=True, nogil=True)
def _systematic(weights: NDArray[np.float64], n: int, offset: float) -> NDArray[np.int64]:  # pragma: no cover
    """Parents of pointers ``(offset + m) / n`` on the weight CDF: for each, the number of CDF
    values at or below it (``searchsorted(cdf, pointers, side="right")``), capped at the last index.
    The pointers rise, so one walk along the CDF finds them all."""
    size = weights.shape[0]
    cdf = np.cumsum(weights)
    cdf /= cdf[-1]
    idx = np.empty(n, dtype=np.int64)
    j = 0
    for m in range(n):
        pointer = (offset + m) / n
        while j < size and cdf[j] <= pointer:
            j += 1
        idx[m] = min(j, size - 1)
    return idx


def low_variance_resample(weights: NDArray[np.float64], n: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """``n`` parent indices by systematic resampling (Probabilistic Robotics Table 4.4).

    One uniform offset ``r ~ U[0, 1/n)``; pointer ``r + m/n`` for ``m = 0..n-1`` walks the weight
    CDF. Each particle is picked ``floor(n w)`` or ``ceil(n w)`` times (lowest possible variance),
    and indices come out sorted.
    """
    return _systematic(np.ascontiguousarray(weights, dtype=np.float64), int(n), rng.random())
