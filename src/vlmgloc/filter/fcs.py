"""Choosing FCS-MCL's likelihood parameters on held-out-from-test data (the mapping sequence).

The score of a parameter set is how much posterior mass the class-vector likelihood alone, under
a uniform prior over the semantic map's cells, puts near the true pose of each query:
``mean_q log( sum_{cells within radius_m and pi/4 of gt_q} softmax_cells(log L_q) )``. It is a proper
scoring rule: it rewards both ranking the right place high and being honest about ambiguity
(an over-confident likelihood that is sometimes wrong scores badly), which is what a particle filter
needs from its measurement model. The four terms of the log likelihood do not depend on the
parameters, so they are computed once and every grid point is a weighted sum of them.

Before the grid, ``count_scale`` is measured, not searched: the median over the queries of the items a
query reports over the items the map's cells at its true pose hold (:func:`count_scale_of`). Without it
the count term compares a detector's 10 items with the 30 a map cell sees, and ranks cells that see
little above the true one (docs/localization.md, "FCS-MCL").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import FcsConfig
from vlmgloc.errors import LocalizationError
from vlmgloc.geometry import angle_diff

__all__ = ["DEFAULT_GRID", "FcsMapLike", "FcsTuning", "count_scale_of", "tune_fcs_parameters"]

DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "sigma_count": (0.5, 1.0, 2.0),
    "sigma_distance_m": (0.75, 1.5, 3.0),
    "sigma_angle_rad": (0.25, 0.5, 1.0),
    "presence_penalty": (0.0, 1.0, 2.0),
    "weight": (0.5, 1.0),
}


@dataclass
class FcsTuning:
    """The chosen parameters, their score, and every grid point's score."""

    best: FcsConfig
    score: float
    table: list[dict[str, float]] = field(default_factory=list)
    n_queries: int = 0
    n_cells: int = 0


COUNT_SCALE_RANGE = (0.05, 2.0)
"""``count_scale`` is measured within these bounds (a query reporting 1/20 or 2x of the view is a broken
map or detector, not a rate to model)."""


def count_scale_of(queries: NDArray[np.float64], cells: NDArray[np.float64], near: NDArray[np.bool_]) -> float:
    """Median over queries of (items the query reports) / (mean items of the map cells near its truth).

    Args:
        queries: (Q, C, 3) query class vectors; cells: (M, C, 3) map class vectors; near: (Q, M) which
            cells are near each query's true pose. Queries whose near cells hold nothing are left out.
    """
    reported = queries[:, :, 0].sum(axis=1)
    per_cell = cells[:, :, 0].sum(axis=1)
    in_view = np.where(near, per_cell[None, :], 0.0).sum(axis=1) / np.maximum(near.sum(axis=1), 1)
    usable = in_view > 0
    if not usable.any():
        return 1.0
    ratio = float(np.median(reported[usable] / in_view[usable]))
    return float(np.clip(ratio, *COUNT_SCALE_RANGE))


def _terms(query: NDArray[np.float64], cells: NDArray[np.float64], count_scale: float) -> NDArray[np.float64]:
    """(4, M) count^2 error, presence mismatches, distance^2 error, angle^2 error for one query."""
    q_here, m_here = query[:, 0] > 0, cells[:, :, 0] > 0
    both = q_here & m_here
    count = ((count_scale * cells[:, :, 0] - query[:, 0]) ** 2).sum(axis=1)
    presence = (q_here ^ m_here).sum(axis=1)
    known = both & np.isfinite(query[:, 1])
    dist = (np.where(known, cells[:, :, 1] - np.nan_to_num(query[:, 1]), 0.0) ** 2).sum(axis=1)
    angle = (np.where(both, angle_diff(cells[:, :, 2], query[:, 2]), 0.0) ** 2).sum(axis=1)
    return np.stack([count, presence, dist, angle])


class FcsMapLike(Protocol):
    """What the tuning reads of ``vlmgloc.semantic.SemanticMap``: cell poses and class vectors."""

    @property
    def poses(self) -> NDArray[np.float64]: ...

    @property
    def class_vectors(self) -> NDArray[np.float32]: ...


def tune_fcs_parameters(
    semantic_map: FcsMapLike,
    queries: NDArray[np.float64],
    truths: NDArray[np.float64],
    rng: np.random.Generator,
    base: FcsConfig | None = None,
    grid: dict[str, tuple[float, ...]] | None = None,
    max_cells: int = 20000,
    radius_m: float = 1.0,
) -> FcsTuning:
    """Grid-search the FCS likelihood parameters.

    Args:
        semantic_map: the map (``poses``, ``class_vectors``).
        queries: (Q, C, 3) query class vectors (from frames with known pose, not test trajectories).
        truths: (Q, 3) their true poses.
        rng: draws the cell subsample when the map has more than ``max_cells`` cells (cells near
            each truth are always kept).
        base: parameters not in the grid are taken from here.
        grid: parameter name -> candidate values (default :data:`DEFAULT_GRID`).
    """
    queries = np.asarray(queries, dtype=np.float64)
    truths = np.asarray(truths, dtype=np.float64)
    if len(queries) == 0 or queries.shape[0] != truths.shape[0]:
        raise LocalizationError(f"FCS tuning needs queries with true poses, got {len(queries)} / {len(truths)}")
    base = base or FcsConfig()
    grid = dict(grid or DEFAULT_GRID)
    poses = np.asarray(semantic_map.poses)
    vectors = np.asarray(semantic_map.class_vectors, dtype=np.float64)
    near = (np.hypot(poses[None, :, 0] - truths[:, None, 0], poses[None, :, 1] - truths[:, None, 1]) <= radius_m) & (
        np.abs(angle_diff(poses[None, :, 2], truths[:, None, 2])) <= np.pi / 4
    )
    keep = np.arange(len(poses))
    if len(poses) > max_cells:
        keep = np.union1d(rng.choice(len(poses), size=max_cells, replace=False), np.flatnonzero(near.any(axis=0)))
    usable = near[:, keep].any(axis=1)
    if not usable.any():
        raise LocalizationError("no query has a semantic map cell near its true pose: cannot tune FCS")
    queries, near = queries[usable], near[usable][:, keep]
    cells = vectors[keep]
    base = base.model_copy(update={"count_scale": count_scale_of(queries, cells, near)})
    terms = np.stack([_terms(q, cells, base.count_scale) for q in queries], axis=1)  # (4, Q, M)
    table = []
    best_score, best_params = -np.inf, None
    names = list(grid)
    for values in itertools.product(*(grid[name] for name in names)):
        params = base.model_copy(update=dict(zip(names, values)))
        log_l = -params.weight * (
            terms[0] / (2 * params.sigma_count**2)
            + params.presence_penalty * terms[1]
            + terms[2] / (2 * params.sigma_distance_m**2)
            + terms[3] / (2 * params.sigma_angle_rad**2)
        )
        log_l -= log_l.max(axis=1, keepdims=True)
        mass = np.where(near, np.exp(log_l), 0.0).sum(axis=1) / np.exp(log_l).sum(axis=1)
        score = float(np.mean(np.log(np.maximum(mass, 1e-300))))
        table.append({**dict(zip(names, map(float, values))), "score": score})
        if score > best_score:
            best_score, best_params = score, params
    assert best_params is not None
    return FcsTuning(best_params, best_score, table, int(usable.sum()), len(keep))
