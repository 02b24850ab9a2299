"""Look-alike places: where else on the map the latest scan fits as well as at the mode (beyond the paper).

A particle filter that has collapsed onto one of several identical rooms holds one tight mode alone,
and every check of that mode against its own evidence passes: the scan fits, the descriptions fit.
What it cannot see is that the same scan fits another room as well, because no particle is left
there. :class:`LookalikeSearch` looks: it scores the scan at a grid of poses over the map's free
space (``GRID_SPACING_M``, ``GRID_HEADINGS``), keeps the best places away from the mode, and refines
each, and the mode, by the same deterministic pattern search, so that the two are compared on equal
terms. The grid is scored on the latest scan alone; the refinement and the comparison may also take
earlier scans (:class:`PathScan`: each where the pose stood when it was taken, by the odometry since),
so that a place the latest scan happens to fit, but the way there does not, is no look-alike. A place
whose per-beam fit to each scan comes within ``estimate.lookalike_fit_margin`` of the mode's is a
look-alike; the localizer withholds ``converged`` while one exists and its own evidence (VLM-GLoc: the
recent descriptions) does not rule it out (``MclLocalizer._lookalike_found``; it passes earlier scans
only for a claim that stands, ``estimate.lookalike_scans``).

This is the global half of als_ros's reliability estimate (Akai, "Reliable Monte Carlo Localization
for Mobile Robots") asked as a question of the map instead of a trained classifier: not "does the
scan fit here" but "does it fit anywhere else as well".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.filter.range_model import LikelihoodField, PreparedScan
from vlmgloc.geometry import angle_diff, se2_compose, se2_inverse, se2_relative
from vlmgloc.maps import OccupancyMap

__all__ = [
    "Lookalikes",
    "PathScan",
    "carried_back",
    "LookalikeSearch",
    "median_semantic_gap",
    "GRID_SPACING_M",
    "GRID_HEADINGS",
    "MAX_GRID_POSES",
    "PLACES",
]

GRID_SPACING_M = 0.25
"""Spacing of the searched positions (free cells thinned to this grid; coarser on maps too large for it)."""
GRID_HEADINGS = 36
"""Headings searched at each position (10 degrees apart)."""
MAX_GRID_POSES = 250_000
"""At most this many grid poses: a larger map is searched on a coarser grid, so one search costs about the
same on any map (about 0.1 s with 60 beams on one core)."""
PLACES = 8
"""Best places away from the mode that are refined and compared."""
REFINE_ROUNDS = 4
"""Rounds of the pattern search; each halves its step."""
RANKED = 50 * PLACES
"""Best grid poses the places are picked from (each at least half ``exclusion_m`` from a better one)."""


@dataclass(frozen=True)
class PathScan:
    """One scan of the recent path: ``back`` carries a pose now to where it stood at the scan
    (``pose_then = pose_now + back``, from the odometry between the two)."""

    scan: PreparedScan
    back: NDArray[np.float64]


def carried_back(odom_then: NDArray[np.float64], odom_now: NDArray[np.float64]) -> NDArray[np.float64]:
    """The ``back`` that carries a pose now to where it stood when the odometry read ``odom_then``
    (the robot has since moved ``odom_then^-1 + odom_now``)."""
    return se2_inverse(se2_relative(odom_then, odom_now))


@dataclass(frozen=True)
class Lookalikes:
    """One search's answer.

    Attributes:
        mode_pose: the mode's pose after refinement; mode_scan_fits: (S,) each path scan's per-beam log
        likelihood there (the latest last).
        poses: (K, 3) the refined places away from the mode, best first; scan_fits: (K, S) theirs.
    """

    mode_pose: NDArray[np.float64]
    mode_scan_fits: NDArray[np.float64]
    poses: NDArray[np.float64]
    scan_fits: NDArray[np.float64]

    @property
    def mode_fit(self) -> float:
        """The mode's path fit: the mean of its scans' per-beam fits."""
        return float(np.mean(self.mode_scan_fits))

    @property
    def fits(self) -> NDArray[np.float64]:
        """(K,) the places' path fits (the order of ``poses``)."""
        return self.scan_fits.mean(axis=1)

    def within(self, margin: float) -> NDArray[np.bool_]:
        """(K,) which places fit every scan of the path at least as well as the mode, less ``margin`` per beam:
        a place that fits one of them clearly worse is not where the robot could have been."""
        return np.all(self.scan_fits >= self.mode_scan_fits[None, :] - margin, axis=1)


class LookalikeSearch:
    """Searches ``occupancy_map`` for the places where a scan fits as well as at a given pose."""

    def __init__(self, field: LikelihoodField, occupancy_map: OccupancyMap, exclusion_m: float):
        self.field = field
        self.map = occupancy_map
        self.exclusion_m = float(exclusion_m)
        self._grid: NDArray[np.float64] | None = None
        self.spacing_m = GRID_SPACING_M

    def grid(self) -> NDArray[np.float64]:
        """(G, 3) the searched poses: free positions on a ``spacing_m`` grid times ``GRID_HEADINGS`` headings."""
        if self._grid is None:
            xy = self.map.cell_to_world(self.map.free_cells.astype(np.float64))
            spacing = GRID_SPACING_M
            if len(xy) and self.map.free_area_m2 / spacing**2 * GRID_HEADINGS > MAX_GRID_POSES:
                spacing = math.sqrt(self.map.free_area_m2 * GRID_HEADINGS / MAX_GRID_POSES)
            self.spacing_m = spacing
            _, first = np.unique(np.floor(xy / spacing).astype(np.int64), axis=0, return_index=True)
            positions = xy[np.sort(first)]
            headings = np.arange(GRID_HEADINGS) * (2.0 * np.pi / GRID_HEADINGS) - np.pi
            self._grid = np.column_stack(
                [np.repeat(positions, GRID_HEADINGS, axis=0), np.tile(headings, len(positions))]
            )
        return self._grid

    def fit(self, poses: NDArray[np.float64], scan: PreparedScan) -> NDArray[np.float64]:
        """(N,) per-beam range log likelihood of ``scan`` at ``poses`` (every beam)."""
        return self.field.evaluate(poses, scan).log_likelihoods() / max(scan.n_judged, 1)

    def path_fits(self, poses: NDArray[np.float64], path: Sequence[PathScan]) -> NDArray[np.float64]:
        """(N, S) the per-beam fit of each of the ``path``'s S scans where ``poses`` stood when it was taken."""
        return np.column_stack([self.fit(se2_compose(poses, step.back), step.scan) for step in path])

    def refine(self, pose: NDArray[np.float64], path: Sequence[PathScan]) -> NDArray[np.float64]:
        """The best pose near ``pose`` by a pattern search over x, y and heading (3 x 3 x 3 steps a round,
        from half the grid spacing and half the heading step, halved each round), by the mean fit to
        ``path``. Deterministic: the filter's random stream is not touched."""
        steps = np.array(np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])).reshape(3, -1).T
        best = np.asarray(pose, dtype=np.float64).copy()
        best_fit = float(self.path_fits(best[None, :], path).mean())
        scale = np.array([0.5 * self.spacing_m, 0.5 * self.spacing_m, np.pi / GRID_HEADINGS])
        for _ in range(REFINE_ROUNDS):
            candidates = best + steps * scale
            fits = self.path_fits(candidates, path).mean(axis=1)
            k = int(np.argmax(fits))
            if fits[k] > best_fit:
                best, best_fit = candidates[k], float(fits[k])
            scale = scale / 2.0
        return best

    def _grid_fits(
        self, grid: NDArray[np.float64], scan: PreparedScan, eligible: NDArray[np.bool_], ranked: int
    ) -> NDArray[np.float64]:
        """(G,) the per-beam fit of ``scan`` at every ``eligible`` grid pose that can rank among the best
        ``ranked`` of them, -inf elsewhere. The same values and ranking as :meth:`fit` over all of them:
        the no-return rays (one raycast per pose and ray, the costly part) only lower a pose's fit, so
        the returns' fit bounds it from above, and the rays are cast only for the poses, best bound first,
        whose bound still reaches the ``ranked``-th best fit found."""
        fits = np.full(len(grid), -np.inf)
        if scan.n_free == 0:
            fits[eligible] = self.fit(grid[eligible], scan)
            return fits
        n = max(scan.n_judged, 1)
        returns = dataclasses.replace(scan, free_angles=np.zeros(0))
        bound = np.full(len(grid), -np.inf)
        bound[eligible] = self.field.evaluate(grid[eligible], returns).log_likelihoods()
        order = np.argsort(-bound, kind="stable")[: int(np.count_nonzero(eligible))]
        chunk = max(4 * ranked, 2000)
        for start in range(0, len(order), chunk):
            rows = order[start : start + chunk]
            fits[rows] = (bound[rows] + self.field.no_return_log_likelihood(grid[rows], scan)) / n
            done = fits[np.isfinite(fits)]
            if start + chunk < len(order) and len(done) >= ranked:
                kth = np.partition(done, len(done) - ranked)[len(done) - ranked]
                if bound[order[start + chunk]] / n < kth:
                    break
        return fits

    def search(self, pose: NDArray[np.float64], scan: PreparedScan, earlier: Sequence[PathScan] = ()) -> Lookalikes:
        """The mode at ``pose`` and up to ``PLACES`` other places where ``scan`` fits best, each refined on
        the path (``earlier`` scans, then ``scan``): a place is at least ``exclusion_m`` from the mode or
        faces more than pi/2 away from it, and at least half ``exclusion_m`` from every better place (or
        facing more than pi/2 away from it)."""
        path = [*earlier, PathScan(scan, np.zeros(3))]
        grid = self.grid()
        near = np.hypot(grid[:, 0] - pose[0], grid[:, 1] - pose[1]) < self.exclusion_m
        near &= np.abs(angle_diff(grid[:, 2], pose[2])) <= np.pi / 2
        fits = self._grid_fits(grid, scan, ~near, RANKED)
        chosen: list[int] = []
        for k in np.argsort(-fits, kind="stable")[:RANKED]:
            if not np.isfinite(fits[k]):
                break
            if all(_apart(grid[k], grid[j], 0.5 * self.exclusion_m) for j in chosen):
                chosen.append(int(k))
                if len(chosen) == PLACES:
                    break
        mode_pose = self.refine(np.asarray(pose, dtype=np.float64), path)
        refined = np.array([self.refine(grid[k], path) for k in chosen]).reshape(-1, 3)
        scan_fits = self.path_fits(refined, path) if len(refined) else np.zeros((0, len(path)))
        order = np.argsort(-scan_fits.mean(axis=1), kind="stable")
        return Lookalikes(mode_pose, self.path_fits(mode_pose[None, :], path)[0], refined[order], scan_fits[order])


def _apart(a: NDArray[np.float64], b: NDArray[np.float64], distance_m: float) -> bool:
    """Whether two poses are different places: ``distance_m`` apart, or facing more than pi/2 apart."""
    return bool(math.hypot(a[0] - b[0], a[1] - b[1]) >= distance_m or abs(float(angle_diff(a[2], b[2]))) > np.pi / 2)


def median_semantic_gap(
    mode_pose: NDArray[np.float64],
    places: NDArray[np.float64],
    observations: Iterable[tuple[Any, NDArray[np.float64]]],
    odom_now: NDArray[np.float64],
    log_likelihood_at: Callable[[Any, NDArray[np.float64]], NDArray[np.float64]],
) -> NDArray[np.float64] | None:
    """(K,) the median, over ``observations`` (each with the odometry at its capture), of each place's
    semantic log likelihood minus the mode's, both scored where they stood at that capture
    (:func:`carried_back`); None without observations."""
    both = np.vstack([np.asarray(mode_pose, dtype=np.float64)[None, :], np.asarray(places, dtype=np.float64)])
    gaps = []
    for observation, capture in observations:
        log_likelihood = log_likelihood_at(observation, se2_compose(both, carried_back(capture, odom_now)))
        gaps.append(log_likelihood[1:] - log_likelihood[0])
    return np.median(np.array(gaps), axis=0) if gaps else None
