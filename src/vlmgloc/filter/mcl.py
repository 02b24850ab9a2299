"""The Monte Carlo localization machinery every localizer shares.

One step: odometry motion model -> measurement updates (the subclass's ``_measure``) -> normalize ->
KLD-sized low-variance resampling when ESS/N falls below ``resample_ess_ratio`` -> dominant-mode
estimate. Weights stay in log space; every draw comes from the generator given to ``reset``.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.confidence import ConfidenceTracker
from vlmgloc.filter.covariance import with_lookalikes
from vlmgloc.filter.estimate import estimate_from_particles
from vlmgloc.filter.kld import kld_sample_size
from vlmgloc.filter.lookalike import LookalikeSearch, PathScan, carried_back, median_semantic_gap
from vlmgloc.filter.motion import sample_motion_model_odometry
from vlmgloc.filter.particles import ParticleSet, effective_sample_size, log_normalize, weighted_median_spread
from vlmgloc.filter.range_model import LikelihoodField, PreparedScan, RangeLikelihood, ScanLike, is_one_sided
from vlmgloc.filter.resampling import low_variance_resample
from vlmgloc.filter.types import Estimate, SemanticObservation
from vlmgloc.geometry import ellipse_semi_major, se2_compose, se2_inverse, se2_relative, wrap_angle
from vlmgloc.maps import OccupancyMap

__all__ = ["MclLocalizer", "StepInfo", "WITHHELD_REASONS", "capped_range_increment"]


@dataclass
class StepInfo:
    """What happened inside the last step (for logs, plots and tests)."""

    frame: int = 0
    semantic_update: bool = False
    seeded: bool = False
    range_beta: float = 0.0
    spread_m: float = math.inf
    resampled: bool = False
    recovered: bool = False
    injection_probability: float = 0.0
    ess_ratio: float = 1.0
    withheld: str | None = None
    """The first check that kept this step's estimate from being ``converged`` (one of
    :data:`WITHHELD_REASONS`), None when it is converged."""
    extra: dict[str, float] = field(default_factory=dict)


WITHHELD_REASONS = (
    "no_mode",
    "spread",
    "competing",
    "scan_fit",
    "jumped",
    "confirming",
    "no_returns",
    "travel",
    "ellipse",
    "lookalike",
    "semantic",
)
"""Why a step did not claim ``converged``, in the order the checks run (``StepInfo.withheld``):
no mode holds ``min_mode_weight``; the mode is wider than ``converged_spread_m``; a competing mode holds
more than ``max_competing_ratio`` of its weight; the scans disagree with it (range health or see-through,
``_scan_agrees``); it jumped from where odometry carries it; it has not yet survived ``confirm_updates``
measurement updates; the scan returned nothing; it has not travelled ``min_alone_travel_m``; its 95 %
ellipse is wider than ``max_converged_ellipse_m``; a look-alike place fits as well; the method's own
evidence disagrees (VLM-GLoc's semantic veto)."""


def capped_range_increment(log_likelihood: NDArray[np.float64], beta: float, cap: float | None) -> NDArray[np.float64]:
    """The range log-weight increment ``beta * (L_n - max L)``, adaptively capped.

    With ``cap`` set, the increment is scaled (never amplified) so that the *median* particle ends
    at most ``cap`` log units below the best one: ``delta *= min(1, cap / -median(delta))``. The
    ranking of particles is kept, but one scan can shift the weight of a typical particle by at most
    a factor ``exp(cap)``, however many beams it has and however sharp sigma_hit is.
    """
    return _capped_increment(
        np.ascontiguousarray(log_likelihood, dtype=np.float64), float(beta), math.inf if cap is None else float(cap)
    )


@numba.njit(cache=True, nogil=True)
def _capped_increment(
    log_likelihood: NDArray[np.float64], beta: float, cap: float
) -> NDArray[np.float64]:  # pragma: no cover
    delta = beta * (log_likelihood - np.max(log_likelihood))
    if cap < np.inf:  # no cap (paper-lab): no median to compute
        gap = -np.median(delta)
        if gap > cap:
            delta *= cap / gap
    return delta


_step_kernels_loaded = False


def _load_step_kernels(config: Config) -> None:
    """Run each compiled kernel of a filter step once on a few throw-away particles, once per process.

    numba loads a kernel from its on-disk cache at its first call (about 0.1 s each, 1 s for a step's
    set): done here, a localizer's construction pays it instead of its first step (the first scan of a
    robot, or the timed steps of an evaluation's first run). Draws come from a generator of its own,
    so the localizer's random stream is untouched.
    """
    global _step_kernels_loaded
    if _step_kernels_loaded:
        return
    rng = np.random.default_rng(0)
    poses = np.column_stack([np.linspace(0.5, 1.5, 16), np.tile([1.0, 2.0], 8), np.zeros(16)])
    weights = np.full(16, 1.0 / 16)
    sample_motion_model_odometry(poses, np.zeros(3), np.array([0.1, 0.0, 0.01]), config.motion, rng)
    weighted_median_spread(poses)
    estimate_from_particles(poses, weights, config.estimate)
    # and with more voxels than DBSCAN is given (the thinned path)
    estimate_from_particles(poses, weights, config.estimate.model_copy(update={"max_cluster_points": 10}))
    low_variance_resample(weights, 16, rng)
    kld_sample_size(poses, config.particles)
    particles = ParticleSet.uniform_weights(poses)
    particles.add_log_likelihood(capped_range_increment(np.zeros(16), 1.0, 1.0))
    log_normalize(particles.log_weights)
    room = OccupancyMap.from_array(np.pad(np.zeros((3, 3), dtype=np.int8), 1, constant_values=100), 1.0)
    scan = PreparedScan.from_arrays(
        np.array([1.0, np.nan]), np.array([0.0, 1.0]), 4.0, no_return=np.array([False, True])
    )
    LikelihoodField(room, config.range_model).evaluate(poses, scan, log_likelihood=True, amcl_weight=True)
    _step_kernels_loaded = True


def _as_odom(odom: object) -> NDArray[np.float64]:
    value = np.asarray(odom, dtype=np.float64).reshape(-1)
    if value.shape != (3,) or not all(math.isfinite(v) for v in value.tolist()):
        raise LocalizationError(f"odometry must be three finite numbers [x, y, theta], got {odom!r}")
    return value


class MclLocalizer:
    """Particles, motion, resampling and the estimate; subclasses add the measurement updates.

    Args:
        occupancy_map: the prior map (free space for sampling, distance field for the range model).
        config: the resolved configuration.
        rng: the generator for every random draw (``reset`` may replace it).
    """

    scores_no_returns = True
    """Whether the range update may also score no-return beams (``range_model.no_returns``)."""

    def __init__(self, occupancy_map: OccupancyMap, config: Config, rng: np.random.Generator):
        self.map = occupancy_map
        self.config = config
        self.field = LikelihoodField(occupancy_map, config.range_model)
        self.lookalikes = LookalikeSearch(self.field, occupancy_map, config.estimate.jump_m)
        self.reset(rng)
        _load_step_kernels(config)

    # ----------------------------------------------------------------- lifecycle
    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        n = self.config.particles.initial_particles or self.config.particles.max_particles
        self.particles = ParticleSet.uniform_weights(self.map.sample_free(n, rng))
        self.previous_odom: NDArray[np.float64] | None = None
        self.frame = 0
        self.info = StepInfo()
        self.last_estimate: Estimate | None = None
        self.confidence = ConfidenceTracker(self.config.estimate)
        self._range_health: deque[float] = deque(maxlen=self.config.estimate.health_window)
        self._see_through: deque[float] = deque(maxlen=self.config.estimate.health_window)
        self._scored_scan: PreparedScan | None = None
        self._beam_mask: NDArray[np.bool_] | None = None
        self._lookalike_scans = 0
        self._lookalike_places: tuple[NDArray[np.float64], NDArray[np.float64] | None] | None = None
        """The look-alike places of the last search (none: an empty array) and the odometry then; None
        before a search of the present mode."""
        self._observations: deque[tuple[SemanticObservation, NDArray[np.float64]]] = deque(
            maxlen=self.config.estimate.lookalike_observations
        )
        self._recent_scans: deque[tuple[PreparedScan, NDArray[np.float64]]] = deque(
            maxlen=max(self.config.estimate.lookalike_scans - 1, 0)
        )
        """The scans before this step's that a look-alike must fit too, with the odometry at each."""
        self._reset_state()

    def _reset_state(self) -> None:
        """Subclass hook: forget method-specific state."""

    def initialize(
        self, pose: NDArray[np.float64], covariance: NDArray[np.float64], odom: NDArray[np.float64] | None = None
    ) -> None:
        """Start over from ``N(pose, covariance)`` (``max_particles`` draws from ``self.rng``), no global seeding."""
        mean = _as_odom(pose)
        cov = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
        eigen = np.linalg.eigvalsh(0.5 * (cov + cov.T))
        if not np.all(np.isfinite(cov)) or eigen.min() < -1e-9:
            raise LocalizationError(f"initial pose covariance is not positive semi-definite (eigenvalues {eigen})")
        samples = self.rng.multivariate_normal(
            mean, cov, size=self.config.particles.max_particles, method="cholesky" if eigen.min() > 0 else "eigh"
        )
        samples[:, 2] = wrap_angle(samples[:, 2])
        self.particles = ParticleSet.uniform_weights(samples)
        self.previous_odom = None if odom is None else _as_odom(odom)
        self.info = StepInfo(frame=self.frame)
        self.last_estimate = None
        self._lookalike_places = None
        self._observations.clear()
        self._recent_scans.clear()
        self._reset_state()
        self._given_pose()

    def _after_motion(self, previous_odom: NDArray[np.float64], odom: NDArray[np.float64]) -> None:
        """Subclass hook: the particles were just moved from ``previous_odom`` to ``odom``."""

    def _given_pose(self) -> None:
        """Subclass hook: the cloud was set from a given pose (skip whatever seeds a global start)."""

    def forget_odometry(self) -> None:
        self.previous_odom = None
        self._recent_scans.clear()

    def step(
        self, odom: NDArray[np.float64], scan: object | None = None, semantic: SemanticObservation | None = None
    ) -> Estimate:
        odom = _as_odom(odom)
        self.info = StepInfo(frame=self.frame)
        increment = None
        if self.previous_odom is not None:
            self.particles.poses = sample_motion_model_odometry(
                self.particles.poses, self.previous_odom, odom, self.config.motion, self.rng
            )
            increment = se2_relative(self.previous_odom, odom)
            self._after_motion(self.previous_odom, odom)
        self.previous_odom = odom
        prepared = self.prepare_scan(scan)
        self._scored_scan = None
        self._measure(prepared, semantic)
        self._maybe_resample()
        self.frame += 1
        estimate = estimate_from_particles(self.particles.poses, self.particles.weights(), self.config.estimate)
        measured = self.info.semantic_update or self.info.range_beta > 0.0
        agrees = estimate.pose is None or self._scan_agrees(estimate.pose, prepared)
        withheld = self._cloud_withheld(estimate, agrees)
        estimate = self.confidence.update(estimate, increment, measured, agrees)
        if withheld is None and not estimate.converged:
            withheld = "jumped" if self.confidence.jumped else "confirming"
        if not self.confidence.held or self.confidence.jumped:
            self._lookalike_places = None
        if estimate.converged:
            withheld = self._unclaimable(estimate, prepared)
            if withheld is not None:
                estimate = dataclasses.replace(estimate, converged=False)
        if estimate.converged and self._lookalike_found(estimate, prepared):
            withheld = "lookalike"
            estimate = dataclasses.replace(estimate, converged=False, covariance=self._lookalike_covariance(estimate))
        if self.config.estimate.lookalike_check and prepared is not None and prepared.n_beams > 0:
            self._recent_scans.append((prepared, odom))
        self.last_estimate = self._vetoed(estimate)
        if estimate.converged and not self.last_estimate.converged:
            withheld = "semantic"
        self.info.withheld = withheld
        return self.last_estimate

    def _cloud_withheld(self, estimate: Estimate, agrees: bool) -> str | None:
        """What in this step's cloud alone keeps it from ``converged`` (``StepInfo.withheld``), or None."""
        if estimate.pose is None:
            return "no_mode"
        if not estimate.spread_m < self.config.estimate.converged_spread_m:
            return "spread"
        if not estimate.converged:
            return "competing"
        return None if agrees else "scan_fit"

    def _unclaimable(self, estimate: Estimate, scan: PreparedScan | None) -> str | None:
        """Why this step may not say ``converged`` at all (``StepInfo.withheld``), or None; it is then
        withdrawn for the step without restarting the confirmation count. Not after a scan that returned
        nothing (a depth camera facing open floor confirms no pose), nor before the mode has been held over
        ``estimate.min_alone_travel_m`` of travel, nor while the 95 % ellipse of the published covariance is
        wider than ``estimate.max_converged_ellipse_m`` (a cloud spread along a rack or diffusing on a turn)."""
        if scan is not None and scan.n_beams == 0:
            return "no_returns"
        if self.confidence.alone_travel_m < self.config.estimate.min_alone_travel_m:
            return "travel"
        limit = self.config.estimate.max_converged_ellipse_m
        fits = limit is None or estimate.covariance is None or ellipse_semi_major(estimate.covariance) <= limit
        return None if fits else "ellipse"

    def _lookalike_found(self, estimate: Estimate, scan: PreparedScan | None) -> bool:
        """Whether another place on the map explains the scans as well as the claimable mode
        (``estimate.lookalike_check``; :mod:`vlmgloc.filter.lookalike`). The map is searched at the mode's
        first claimable step with a scan and every ``estimate.lookalike_every`` scans after; the answer
        holds in between and is forgotten when the mode is lost or jumps. Before a claim, a place that fits
        the latest scan as well withholds it; a claim that stands is withdrawn only for a place that fits
        each of the latest ``estimate.lookalike_scans`` scans as well (``_search_lookalikes``). It changes
        what is published, not the particles: the state, and a covariance that spans the places
        (``_lookalike_covariance``); no random number is drawn."""
        cfg = self.config.estimate
        if not cfg.lookalike_check or estimate.pose is None:
            return False
        if scan is not None and scan.n_beams > 0:
            self._lookalike_scans += 1
            if self._lookalike_places is None or self._lookalike_scans >= cfg.lookalike_every:
                standing = (
                    self._lookalike_places is not None
                    and self.last_estimate is not None
                    and self.last_estimate.converged
                )
                self._lookalike_places = (self._search_lookalikes(estimate.pose, scan, standing), self.previous_odom)
                self._lookalike_scans = 0
        return self._lookalike_places is not None and len(self._lookalike_places[0]) > 0

    def _search_lookalikes(
        self, pose: NDArray[np.float64], scan: PreparedScan, standing: bool = False
    ) -> NDArray[np.float64]:
        """(K, 3) the look-alike places of the mode at ``pose`` the semantic evidence does not rule out,
        searched on ``scan``. Compared on it alone, or, for a ``standing`` claim, on it and the
        ``estimate.lookalike_scans`` - 1 scans before, each where the place and the mode stood then: the
        way there must fit too. A claim takes the conservative side, a withdrawal the path's evidence,
        so one scan that fits elsewhere does not withdraw a claim the path rules in."""
        now = self.previous_odom
        earlier = []
        if standing and now is not None:
            earlier = [PathScan(s, carried_back(o, now)) for s, o in self._recent_scans]
        found = self.lookalikes.search(pose, scan, earlier)
        close = found.within(self.config.estimate.lookalike_fit_margin)
        self.info.extra["lookalike_margin"] = (
            float(np.max(found.fits) - found.mode_fit) if len(found.fits) else -math.inf
        )
        if not close.any():
            return np.zeros((0, 3))
        ruled_out = self._lookalikes_ruled_out(found.mode_pose, found.poses[close])
        self.info.extra["lookalikes"] = float(np.sum(~ruled_out))
        return found.poses[close][~ruled_out]

    def _lookalike_covariance(self, estimate: Estimate) -> NDArray[np.float64] | None:
        """The estimate's covariance spanning the look-alike places of the last search, carried by the
        odometry since (:func:`vlmgloc.filter.covariance.with_lookalikes`): the pose may be there."""
        if estimate.covariance is None or estimate.pose is None or self._lookalike_places is None:
            return estimate.covariance
        places, odom_then = self._lookalike_places
        if odom_then is not None and self.previous_odom is not None:
            places = se2_compose(places, se2_relative(odom_then, self.previous_odom))
        return with_lookalikes(estimate.covariance, estimate.pose, places)

    def remember_observation(self, semantic: SemanticObservation) -> None:
        """Keep a semantic observation the filter just applied, with the odometry at its capture, to check
        look-alike places against (``estimate.lookalike_observations``)."""
        if self.previous_odom is None:
            return
        capture = self.previous_odom
        if semantic.capture_offset is not None:
            capture = se2_compose(capture, se2_inverse(np.asarray(semantic.capture_offset, dtype=np.float64)))
        self._observations.append((semantic, np.asarray(capture, dtype=np.float64)))

    def _lookalikes_ruled_out(self, mode_pose: NDArray[np.float64], poses: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(K,) which look-alike places (K, 3) the recent semantic observations rule out against the mode at
        ``mode_pose``: each observation is scored where the place and the mode stood at its capture, and a
        place whose median log likelihood gap is below ``-estimate.lookalike_semantic_margin`` is ruled out.
        The aisles of a store look alike to a scan, not to a camera reading their shelves. Without
        observations (AMCL) none is ruled out."""
        if self.previous_odom is None or not len(poses):
            return np.zeros(len(poses), dtype=bool)
        gaps = median_semantic_gap(
            mode_pose, poses, self._observations, self.previous_odom, self._semantic_log_likelihood_at
        )
        if gaps is None:
            return np.zeros(len(poses), dtype=bool)
        return gaps < -self.config.estimate.lookalike_semantic_margin

    def _semantic_log_likelihood_at(
        self, semantic: SemanticObservation, poses_at_capture: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Subclass hook (of a method that calls :meth:`remember_observation`): the semantic log likelihood
        of ``semantic`` at capture-time poses (N, 3), as the method weighs it."""
        raise NotImplementedError

    def _scan_agrees(self, pose: NDArray[np.float64], scan: PreparedScan | None) -> bool:
        """Whether the scans agree with the mode at ``pose``, over the last ``estimate.health_window``
        scans (True until a scan has been seen): the median per-beam range log likelihood there is at
        least ``estimate.min_range_health``, and the median share of beams that see through the map
        there (:meth:`LikelihoodField.see_through_share`) at most ``estimate.max_see_through``."""
        cfg = self.config.estimate
        if scan is not None and scan.n_judged:
            # a scan of no-return beams only can rule a pose out (a ray through a mapped wall), never in:
            # its values enter the windows only where they count against the pose
            returned = scan.n_beams > 0
            health = float(self.field.evaluate(pose[None, :], scan).log_likelihoods()[0]) / scan.n_judged
            if returned or health < 0.0:
                self._range_health.append(health)
            self.info.extra["range_health"] = health
            if cfg.max_see_through is not None:
                through = self.field.see_through_share(pose, scan, cfg.see_through_margin_m)
                if returned or through > 0.0:
                    self._see_through.append(through)
                self.info.extra["see_through"] = through
        if not self._range_health:
            return True
        fits = float(np.median(self._range_health)) >= cfg.min_range_health
        if fits and cfg.max_see_through is not None and self._see_through:
            fits = float(np.median(self._see_through)) <= cfg.max_see_through
        return fits

    def _vetoed(self, estimate: Estimate) -> Estimate:
        """Subclass hook: ``estimate`` with ``converged`` withdrawn where the method's own evidence
        disagrees with a mode the scans confirm (``self.confidence.confirmed``)."""
        return estimate

    # ----------------------------------------------------------------- pieces
    def prepare_scan(self, scan: object | None) -> PreparedScan | None:
        """A :class:`PreparedScan` from a ``Scan`` (beam subsample), or the prepared scan itself."""
        if scan is None or isinstance(scan, PreparedScan):
            return scan
        if not isinstance(scan, ScanLike):
            raise LocalizationError(f"scan must be a vlmgloc.data.Scan or a PreparedScan, got {type(scan).__name__}")
        cfg = self.config.range_model
        return PreparedScan.from_scan(scan, cfg.max_beams, self._scores_no_returns_of(scan), cfg.max_no_return_beams)

    def _scores_no_returns_of(self, scan: ScanLike) -> bool:
        """Whether ``scan``'s no-return beams are scored (``range_model.no_returns``; auto: one-sided scans)."""
        rule = self.config.range_model.no_returns
        if not self.scores_no_returns or rule == "never":
            return False
        return rule == "always" or is_one_sided(scan.angles())

    def _measure(self, scan: PreparedScan | None, semantic: SemanticObservation | None) -> None:
        raise NotImplementedError

    def cloud_spread(self) -> float:
        """sigma_t: median distance of particles from their coordinate-wise median (the paper's formula)."""
        return weighted_median_spread(self.particles.poses)

    def range_log_likelihood(self, scan: PreparedScan) -> NDArray[np.float64]:
        """sum_b log p_b of every particle, on the beams this step scores."""
        return self.scan_likelihood(self.particles.poses, scan).log_likelihoods()

    def scan_likelihood(
        self, poses: NDArray[np.float64], scan: PreparedScan, log_likelihood: bool = True, amcl_weight: bool = False
    ) -> RangeLikelihood:
        """``poses`` scored against ``scan`` for the cloud's weights: on every beam, or with
        ``range_model.beam_skip`` while the cloud holds one tight mode (``confidence.held`` of the last
        step, as nav2 skips beams only in a converged cloud) on the beams the cloud explains, chosen
        once per scan. Whatever judges a mode (the health check, the recovery monitor, a challenge)
        scores every beam with ``self.field`` instead: skipping must not hide a misfit."""
        return self.field.evaluate(poses, scan, log_likelihood, amcl_weight, beams=self._scored_beams(scan))

    def beams_skipped(self, scan: PreparedScan) -> bool:
        """Whether this step's weights leave some of ``scan``'s beams out (beam skipping)."""
        return self._scored_beams(scan) is not None

    def _scored_beams(self, scan: PreparedScan) -> NDArray[np.bool_] | None:
        if not self.config.range_model.beam_skip or not self.confidence.held:
            return None
        if self._scored_scan is not scan:
            self._scored_scan = scan
            self._beam_mask = self.field.beam_mask(self.particles.poses, scan)
            self.info.extra["beams_skipped"] = 0.0 if self._beam_mask is None else float(np.sum(~self._beam_mask))
        return self._beam_mask

    def _injection_probability(self) -> float:
        """Subclass hook: share of resampled particles replaced by uniform ones (Augmented MCL)."""
        return 0.0

    def _maybe_resample(self) -> None:
        weights = self.particles.weights()
        n = len(weights)
        ess_ratio = effective_sample_size(weights) / n
        self.info.ess_ratio = ess_ratio
        if ess_ratio >= self.config.particles.resample_ess_ratio:
            return
        cfg = self.config.particles
        full = low_variance_resample(weights, cfg.max_particles, self.rng)
        target = kld_sample_size(self.particles.poses[full], cfg)
        idx = full if target == cfg.max_particles else low_variance_resample(weights, target, self.rng)
        poses = self.particles.poses[idx]
        p_inject = self._injection_probability()
        self.info.injection_probability = p_inject
        if p_inject > 0.0:
            fresh = np.flatnonzero(self.rng.random(len(poses)) < p_inject)
            if len(fresh):
                poses[fresh] = self.map.sample_free(len(fresh), self.rng)
        self.particles = ParticleSet.uniform_weights(poses)
        self.info.resampled = True

    def inject(self, new_poses: NDArray[np.float64], weight_share: float | None = None) -> None:
        """Replace a random subset of particles by ``new_poses``: each new one gets the mean weight 1/N, or,
        with ``weight_share``, the new ones together carry that share of the weight and the particles kept
        the rest, in their old proportions (so a mode keeps most of its weight through an injection)."""
        n = len(self.particles)
        count = min(len(new_poses), n)
        if count == 0:
            return
        idx = np.sort(self.rng.choice(n, size=count, replace=False))
        self.particles.poses[idx] = new_poses[:count]
        log_w = self.particles.log_weights.copy()
        if weight_share is None or count == n:
            log_w[idx] = -np.log(n)
        else:
            kept = np.ones(n, dtype=bool)
            kept[idx] = False
            log_w[kept] = log_normalize(log_w[kept]) + np.log1p(-weight_share)
            log_w[idx] = np.log(weight_share / count)
        self.particles.log_weights = log_normalize(log_w)
