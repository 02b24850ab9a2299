"""Recovery from a wrong mode (beyond the paper; ``config.recovery``, off in the paper presets).

* :class:`SemanticRecoveryMonitor` (VLM-GLoc): at every semantic update *while there is an
  estimate* (a wrong mode can only be left once one has been chosen) the localizer reports two
  health signals of the estimate's mode (the particles within ``dbscan_eps`` and pi/4 of it): the
  *semantic gap* ``max_cells cos(e_t, e_i) - max_mode cos(e_t, E_M(x_n))`` (how much better some map
  cell explains the query than the best hypothesis of the mode) and the *range health*
  ``max_mode L_range(z_t | x_n) / B`` (the best per-beam range log likelihood in the mode). When the
  *median* gap of the last ``window`` updates exceeds ``semantic_drop``, or the median range health
  falls below ``range_threshold`` (either signal suffices), it asks for an
  injection, at most once per ``cooldown`` frames. Medians, not means: one odd VLM description or
  one cluttered scan must not trigger it; a majority of the window must.
* :class:`Challenge` (VLM-GLoc): while the cloud holds a tight mode (``ConfidenceTracker.held``), the
  candidates a recovery draws do not enter the cloud at once. A candidate drawn from the semantic
  proposal was chosen *because* it explains the latest description; given the mean weight 1/N and the
  next semantic boost, half the particles at such places took the mode from a right pose whenever
  the descriptions disagreed with the map (a month-later change, another camera or vocabulary).
  They are tracked apart instead, grouped into places, each a small cloud moved by the same odometry,
  scored by the same semantic and range terms as the cloud (the range term uncapped: it is a test
  between hypotheses, not a weight update) and resampled within itself, and replace particles only
  when, after ``challenge_updates`` semantic updates, the best place's marginal likelihood exceeds the
  tracked mode's by ``challenge_log_ratio`` (:class:`Challenge`), unless the mode fits the latest scan
  and the winner fits it worse (``challenge_fit_margin``). Otherwise they are dropped. This is als_ros's fusion of global
  localization candidates by importance sampling (Akai, "Reliable Monte Carlo Localization for
  Mobile Robots"), where a candidate far from the predictive distribution must bring overwhelming
  likelihood, applied to semantic candidates over a window instead of one scan.
* :class:`AugmentedMclMonitor` (AMCL): Probabilistic Robotics Table 8.3. Short- and long-term averages
  ``w_fast``, ``w_slow`` of the mean measurement likelihood; at resampling each particle is replaced
  by a uniform one with probability ``max(0, 1 - w_fast / w_slow)``.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import AmclConfig, EstimateConfig, RecoveryConfig
from vlmgloc.filter.estimate import weighted_dbscan
from vlmgloc.filter.particles import log_normalize
from vlmgloc.filter.resampling import low_variance_resample

__all__ = ["SemanticRecoveryMonitor", "Challenge", "candidate_groups", "AugmentedMclMonitor"]


class SemanticRecoveryMonitor:
    """Watches semantic gap and range health; says when to re-inject particles."""

    def __init__(self, config: RecoveryConfig):
        self.config = config
        self._gaps: deque[float] = deque(maxlen=config.window)
        self._range: deque[float] = deque(maxlen=config.window)
        self._mode_gaps: deque[float] = deque(maxlen=config.dispute_window)
        self._last_recovery: int | None = None

    def observe(self, semantic_gap: float | None, range_health: float | None) -> None:
        """Record one semantic update (either signal may be missing)."""
        if semantic_gap is not None:
            self._gaps.append(float(semantic_gap))
            self._mode_gaps.append(float(semantic_gap))
        if range_health is not None:
            self._range.append(float(range_health))

    @property
    def mode_disputed(self) -> bool:
        """The mode's median semantic gap over its last ``dispute_window`` semantic updates, which a
        challenge it survives does not restart, exceeds ``dispute_gap``: the descriptions keep
        pointing elsewhere however often the places they point to lose."""
        gap = self.config.dispute_gap
        full = len(self._mode_gaps) == self._mode_gaps.maxlen
        return gap is not None and full and float(np.median(self._mode_gaps)) > gap

    def mode_replaced(self) -> None:
        """Particles entered the cloud: the mode's gap history starts again."""
        self._mode_gaps.clear()

    @property
    def semantic_low(self) -> bool:
        full = len(self._gaps) == self._gaps.maxlen
        return full and float(np.median(self._gaps)) > self.config.semantic_drop

    @property
    def range_low(self) -> bool:
        full = len(self._range) == self._range.maxlen
        return full and float(np.median(self._range)) < self.config.range_threshold

    def should_recover(self, frame: int) -> bool:
        """True when recovery is enabled, the signals say so and the cooldown has passed."""
        if not self.config.enabled:
            return False
        if self._last_recovery is not None and frame - self._last_recovery < self.config.cooldown:
            return False
        return self.semantic_low or self.range_low

    def recovered(self, frame: int) -> None:
        """Note an injection: the windows restart so the new particles get a fair hearing."""
        self._last_recovery = frame
        self._gaps.clear()
        self._range.clear()


class Challenge:
    """Recovery candidates tracked apart from the cloud, as small clouds of their own, until one beats
    the tracked mode or the challenge gives up.

    The candidates are grouped into places (:func:`candidate_groups`); each place is a particle cloud
    of its own, weighted and resampled like the main one, and the tracked mode is the main cloud's
    particles of that mode. Each side's *evidence* is its marginal log likelihood summed over the
    updates, ``sum_t log sum_i w_i(t) exp(Delta_i(t))`` (sequential importance sampling: the
    normalized weights of the side before the measurement), and ``margin`` is the best place's
    evidence minus the mode's. Like is compared with like: one path (the best of a few hundred)
    against the mode's weight-averaged likelihood let the luckiest of several hundred wrong paths
    through a store of look-alike shelves win by tens of log units, and one path against the
    mode's best particle per update let a right place lose by its path's odometry drift alone,
    which the mode's resampled particles never pay (``benchmarks/confidence_analysis.py``).
    Candidates no place holds (noise) move along and enter with a winner but cannot win themselves.
    """

    def __init__(self, poses: NDArray[np.float64], groups: NDArray[np.int64], config: RecoveryConfig):
        order = np.argsort(groups, kind="stable")
        labels = np.asarray(groups)[order]
        held = labels >= 0
        self.config = config
        self.poses = np.array(poses, dtype=np.float64)[order]
        self._held = np.flatnonzero(held)
        place_labels = labels[held]
        first = np.ones(len(place_labels), dtype=bool)
        first[1:] = place_labels[1:] != place_labels[:-1]
        self._starts = np.flatnonzero(first)
        self._place_of = np.cumsum(first) - 1
        self._ends = np.r_[self._starts[1:], len(place_labels)]
        sizes = self._ends - self._starts
        self.log_weights = -np.log(sizes)[self._place_of]
        self.evidence = np.zeros(len(sizes))
        self.mode_evidence = 0.0
        self.semantic_updates = 0
        self.mode_fit: float | None = None
        self.place_fit = np.full(len(sizes), -np.inf)

    @property
    def places(self) -> int:
        return len(self.evidence)

    def add(
        self,
        candidate_increments: NDArray[np.float64],
        mode_increments: NDArray[np.float64],
        mode_log_weights: NDArray[np.float64],
        semantic: bool,
    ) -> None:
        """One measurement: the log likelihood increments of each candidate (in ``poses`` order) and of
        each mode particle, with the mode particles' log weights before it."""
        if self.places:
            scored = self.log_weights + np.asarray(candidate_increments)[self._held]
            gain = _group_logsumexp(scored, self._starts)
            self.evidence += gain
            self.log_weights = scored - gain[self._place_of]
        prior = log_normalize(mode_log_weights)
        self.mode_evidence += float(np.logaddexp.reduce(prior + np.asarray(mode_increments)))
        self.semantic_updates += int(semantic)

    def record_fit(self, candidate_fit: NDArray[np.float64], mode_fit: float) -> None:
        """The latest scan's per-beam range log likelihood of each candidate (in ``poses`` order) and of
        the mode's best particle: how well each side fits what the robot sees now."""
        self.mode_fit = float(mode_fit)
        if self.places:
            fit = np.asarray(candidate_fit, dtype=np.float64)[self._held]
            self.place_fit = np.maximum.reduceat(fit, self._starts)

    def fits_worse(self, margin: float | None, min_fit: float) -> bool:
        """Whether the best place (by evidence) fits the latest scan worse, by more than ``margin`` per
        beam, than a mode that fits it (its best particle at least ``min_fit`` per beam): a winner on
        the summed evidence that the scan of now contradicts. False when ``margin`` is None."""
        if margin is None or self.mode_fit is None or not self.places or self.mode_fit < min_fit:
            return False
        return bool(self.place_fit[int(np.argmax(self.evidence))] < self.mode_fit - margin)

    def resample(self, rng: np.random.Generator) -> None:
        """Resample each place within itself when its effective sample size falls below half its size."""
        if not self.places:
            return
        weights = np.exp(self.log_weights)
        ess = 1.0 / np.add.reduceat(weights * weights, self._starts)
        for place in np.flatnonzero(ess < 0.5 * (self._ends - self._starts)):
            start, end = self._starts[place], self._ends[place]
            parents = start + low_variance_resample(weights[start:end], end - start, rng)
            rows = self._held[start:end]
            self.poses[rows] = self.poses[self._held[parents]]
            self.log_weights[start:end] = -np.log(end - start)

    @property
    def margin(self) -> float:
        return float(np.max(self.evidence)) - self.mode_evidence if self.places else -np.inf

    @property
    def decided(self) -> bool:
        return self.semantic_updates >= self.config.challenge_updates

    @property
    def won(self) -> bool:
        return self.decided and self.margin >= self.config.challenge_log_ratio


MIN_PLACE_CANDIDATES = 5
"""A place holds at least this many candidates (fewer: too few to resample as a cloud)."""


def _group_logsumexp(values: NDArray[np.float64], starts: NDArray[np.int64]) -> NDArray[np.float64]:
    """``log sum exp`` of each run ``values[starts[g]:starts[g + 1]]``."""
    peak = np.maximum.reduceat(values, starts)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    lengths = np.diff(np.r_[starts, len(values)])
    return peak + np.log(np.add.reduceat(np.exp(values - np.repeat(peak, lengths)), starts))


def candidate_groups(poses: NDArray[np.float64], config: EstimateConfig) -> NDArray[np.int64]:
    """Places among recovery candidates: DBSCAN clusters (the estimate's eps and heading scale) of at
    least ``MIN_PLACE_CANDIDATES`` candidates; -1 for candidates no place holds."""
    if len(poses) == 0:
        return np.zeros(0, dtype=np.int64)
    scale = config.heading_scale_m
    features = np.column_stack([poses[:, 0], poses[:, 1], scale * np.cos(poses[:, 2]), scale * np.sin(poses[:, 2])])
    share = np.full(len(poses), 1.0 / len(poses))
    core = (MIN_PLACE_CANDIDATES - 0.5) / len(poses)  # a core sees this many candidates within eps, itself included
    return weighted_dbscan(features, share, config.dbscan_eps, core)


class AugmentedMclMonitor:
    """``w_slow`` / ``w_fast`` averages of the mean measurement likelihood (Table 8.3); ``enabled`` is the
    run's recovery switch, and a rate of 0 (Nav2 amcl's default) also means no injection."""

    def __init__(self, config: AmclConfig, enabled: bool):
        self.config = config
        self.enabled = enabled and config.alpha_slow > 0.0 and config.alpha_fast > 0.0
        self.w_slow = 0.0
        self.w_fast = 0.0

    def observe(self, mean_likelihood: float) -> None:
        if not np.isfinite(mean_likelihood) or mean_likelihood <= 0.0:
            return
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = float(mean_likelihood)
            return
        self.w_slow += self.config.alpha_slow * (mean_likelihood - self.w_slow)
        self.w_fast += self.config.alpha_fast * (mean_likelihood - self.w_fast)

    @property
    def injection_probability(self) -> float:
        if not self.enabled or self.w_slow <= 0.0:
            return 0.0
        return max(0.0, 1.0 - self.w_fast / self.w_slow)
