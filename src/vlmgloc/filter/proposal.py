"""The inverse semantic proposal q(x | I_t): a Gaussian mixture around the top-K map cells.

Mixture weights are ``pi_k ∝ exp(tau * s_k)``, the same sharpness as the semantic likelihood
``exp(tau * cos)`` (the paper's literal ``exp(s_k / tau)`` would, with cosines in [-1, 1] and
tau = 10, be nearly uniform over the top-K; see ``docs/localization.md``). In the lab preset (``range_mode = "rerank"``) the current scan re-scores the best
``rerank_top_k`` candidates before sampling (see :func:`rerank_candidates`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import RangeMode
from vlmgloc.config import SemanticFilterConfig
from vlmgloc.filter.semantic_model import SemanticMapLike
from vlmgloc.geometry import wrap_angle
from vlmgloc.maps import OccupancyMap

__all__ = ["ProposalMixture", "build_proposal", "rerank_candidates", "sample_proposal"]

RangeScorer = Callable[[NDArray[np.float64]], NDArray[np.float64]]
"""Poses (P, 3) -> (P,) range log likelihood of the current scan."""

_FREE_SPACE_TRIES = 4


@dataclass
class ProposalMixture:
    """Mixture components: means (K, 3) and normalized weights (K,), plus the cosines behind them."""

    means: NDArray[np.float64]
    weights: NDArray[np.float64]
    scores: NDArray[np.float64]


def _softmax(logits: NDArray[np.float64]) -> NDArray[np.float64]:
    e = np.exp(logits - logits.max())
    return e / e.sum()


def rerank_candidates(
    means: NDArray[np.float64],
    logits: NDArray[np.float64],
    scorer: RangeScorer,
    config: SemanticFilterConfig,
    heading_bin_rad: float,
    cell_m: float,
) -> NDArray[np.float64]:
    """Lab preset: let the scan re-score the ``rerank_top_k`` best candidates (in place on ``means``).

    Each candidate's pose is only known to its map cell (grid spacing ``cell_m``, heading bin
    ``heading_bin_rad``), so it is tried at ``rerank_xy_steps^2 x rerank_heading_steps`` poses spread
    evenly across its cell; its range score ``r_k`` is the best of them and its mean moves there.
    Logits become ``logit_k + beta_rerank * (r_k - max_j r_j)`` for the reranked candidates (the best
    keeps its logit, the others lose mass in proportion to how much worse the scan fits); candidates
    beyond ``rerank_top_k`` keep theirs. Returns the new logits.
    """
    k = min(config.rerank_top_k, len(means))
    if k == 0 or config.beta_rerank == 0.0:
        return logits
    nx, nh = config.rerank_xy_steps, config.rerank_heading_steps
    offsets_xy = (np.arange(nx) - (nx - 1) / 2.0) * (cell_m / nx)
    offsets_h = (np.arange(nh) - (nh - 1) / 2.0) * (heading_bin_rad / nh)
    ox, oy, oh = np.meshgrid(offsets_xy, offsets_xy, offsets_h, indexing="ij")
    offsets = np.column_stack([ox.ravel(), oy.ravel(), oh.ravel()])
    trial = means[:k, None, :] + offsets[None, :, :]
    trial[..., 2] = wrap_angle(trial[..., 2])
    scores = scorer(trial.reshape(-1, 3)).reshape(k, len(offsets))
    best = np.argmax(scores, axis=1)
    means[:k] = trial[np.arange(k), best]
    r = scores[np.arange(k), best]
    out = logits.copy()
    out[:k] += config.beta_rerank * (r - r.max())
    return out


def build_proposal(
    semantic_map: SemanticMapLike,
    embedding: NDArray[np.float32],
    config: SemanticFilterConfig,
    range_scorer: RangeScorer | None = None,
) -> ProposalMixture | None:
    """The mixture for one query embedding (None when the map has no cell or the query is empty)."""
    if embedding is None or not np.any(embedding):
        return None
    idx, top_scores = semantic_map.top_k(embedding, config.top_k)
    if len(idx) == 0:
        return None
    scores = np.asarray(top_scores, dtype=np.float64)
    means = np.array(semantic_map.poses[idx], dtype=np.float64)
    tau = config.temperature
    logits: NDArray[np.float64] = tau * scores
    if range_scorer is not None and config.range_mode == RangeMode.RERANK:
        grid = getattr(semantic_map, "grid", None)
        heading_bin = 2.0 * np.pi / grid.heading_bins if grid is not None else 2.0 * np.pi
        cell = grid.spacing if grid is not None else 0.0
        logits = rerank_candidates(means, logits, range_scorer, config, heading_bin, cell)
    return ProposalMixture(means, _softmax(logits), scores)


def sample_proposal(
    mixture: ProposalMixture,
    n: int,
    config: SemanticFilterConfig,
    rng: np.random.Generator,
    occupancy_map: OccupancyMap | None = None,
) -> NDArray[np.float64]:
    """``n`` poses from the mixture with Gaussian noise (sigma_xy, sigma_xy, sigma_theta).

    With a map, samples whose noise put them outside free space are redrawn (up to a few times),
    then left at their component mean, which is a free cell by construction of the semantic map.
    """
    component = rng.choice(len(mixture.weights), size=n, p=mixture.weights)
    means = mixture.means[component]
    sigma = np.array([config.seed_sigma_xy_m, config.seed_sigma_xy_m, config.seed_sigma_theta_rad])
    samples = means + rng.standard_normal((n, 3)) * sigma
    if occupancy_map is not None:
        for _ in range(_FREE_SPACE_TRIES):
            bad = np.flatnonzero(~occupancy_map.is_free(samples[:, :2]))
            if len(bad) == 0:
                break
            samples[bad] = means[bad] + rng.standard_normal((len(bad), 3)) * sigma
        else:
            bad = np.flatnonzero(~occupancy_map.is_free(samples[:, :2]))
            samples[bad, :2] = means[bad, :2]
    samples[:, 2] = wrap_angle(samples[:, 2])
    return samples
