"""Low-variance (systematic) resampling: weights in, parent indices out."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["low_variance_resample"]


def low_variance_resample(weights: NDArray[np.float64], n: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """``n`` parent indices by systematic resampling (Probabilistic Robotics Table 4.4).

    One uniform offset ``r ~ U[0, 1/n)``; pointer ``r + m/n`` for ``m = 0..n-1`` walks the weight
    CDF. Each particle is picked ``floor(n w)`` or ``ceil(n w)`` times (lowest possible variance),
    and indices come out sorted.
    """
    weights = np.asarray(weights, dtype=np.float64)
    cdf = np.cumsum(weights)
    cdf /= cdf[-1]
    pointers = (rng.random() + np.arange(n)) / n
    idx = np.searchsorted(cdf, pointers, side="right")
    return np.minimum(idx, len(weights) - 1).astype(np.int64)
