"""VLM-GLoc's hierarchical semantic MCL (Section 4.3, Appendix D) and ``make_localizer``.

Per frame: odometry motion -> (semantic frame) seed from the inverse semantic proposal once, then
``w *= exp(alpha * tau * cos(e_t, E_M(x)))`` -> range ``w *= L_range^beta_t`` with ``beta_t`` =
``beta_before`` until the cloud's median spread falls below ``convergence_spread_m``, then
``beta_after`` (adaptively capped by ``range_log_cap``) -> resample when ESS is low -> dominant
DBSCAN mode. ``range_mode = "rerank"`` (lab) additionally lets the scan rerank the proposal's best
candidates whenever particles are seeded. With ``recovery.enabled`` a wrong mode is left by
re-injecting particles from the proposal of the current observation (``vlmgloc.filter.recovery``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Method, RangeMode
from vlmgloc.config import Config
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.mcl import MclLocalizer, capped_range_increment
from vlmgloc.filter.motion import sample_motion_model_odometry
from vlmgloc.filter.proposal import RangeScorer, build_proposal, sample_proposal
from vlmgloc.filter.range_model import PreparedScan
from vlmgloc.filter.recovery import Challenge, SemanticRecoveryMonitor, candidate_groups
from vlmgloc.filter.semantic_model import SemanticMapLike, SemanticQuery
from vlmgloc.filter.types import Estimate, Localizer, SemanticObservation
from vlmgloc.geometry import angle_diff
from vlmgloc.maps import OccupancyMap

__all__ = ["SemanticObservation", "Estimate", "Localizer", "VlmGlocLocalizer", "make_localizer", "METHODS"]

METHODS: tuple[Method, ...] = tuple(Method)


class VlmGlocLocalizer(MclLocalizer):
    """VLM-GLoc: text-embedding semantics first, range once the cloud has converged."""

    def __init__(
        self, occupancy_map: OccupancyMap, semantic_map: SemanticMapLike, config: Config, rng: np.random.Generator
    ):
        cfg = config.semantic
        with_retrieval = getattr(semantic_map, "with_retrieval", None)
        if with_retrieval is not None:  # a SemanticMap: answer queries as configured (other maps are exact)
            semantic_map = with_retrieval(cfg.retrieval, cfg.hnsw_min_strings, cfg.hnsw_ef_search)
        self.semantic_map = semantic_map
        super().__init__(occupancy_map, config, rng)

    def _reset_state(self) -> None:
        self.initialized = False
        self.monitor = SemanticRecoveryMonitor(self.config.recovery)
        self.challenge: Challenge | None = None
        self._observation: SemanticObservation | None = None

    def _given_pose(self) -> None:
        self.initialized = True  # no inverse-semantic seeding over a given pose

    def _after_motion(self, previous_odom: NDArray[np.float64], odom: NDArray[np.float64]) -> None:
        """Candidates under challenge move with the cloud."""
        if self.challenge is not None:
            self.challenge.poses = sample_motion_model_odometry(
                self.challenge.poses, previous_odom, odom, self.config.motion, self.rng
            )

    # ----------------------------------------------------------------- proposal
    def _range_scorer(self, scan: PreparedScan | None) -> RangeScorer | None:
        if scan is None or scan.n_judged == 0 or self.config.semantic.range_mode != RangeMode.RERANK:
            return None
        observation = self._observation
        if observation is not None and observation.capture_offset is not None:
            # candidates are capture-time poses; the scan is of now
            return lambda poses: self.field.evaluate(observation.carried_forward(poses), scan).log_likelihoods()
        return lambda poses: self.field.evaluate(poses, scan).log_likelihoods()

    def proposal_samples(
        self, embedding: NDArray[np.float32], n: int, scan: PreparedScan | None
    ) -> NDArray[np.float64]:
        """``n`` poses from the inverse semantic proposal of ``embedding`` ((0, 3) if it has none),
        carried forward to now when the observation being applied is a delayed one."""
        mixture = build_proposal(self.semantic_map, embedding, self.config.semantic, self._range_scorer(scan))
        if mixture is None or n <= 0:
            return np.zeros((0, 3))
        seeds = sample_proposal(mixture, n, self.config.semantic, self.rng, self.map)
        return seeds if self._observation is None else self._observation.carried_forward(seeds)

    def _seed(self, embedding: NDArray[np.float32], scan: PreparedScan | None) -> None:
        n = int(round(self.config.semantic.seed_fraction * len(self.particles)))
        seeds = self.proposal_samples(embedding, n, scan)
        if len(seeds):
            self.inject(seeds)
            self.info.seeded = True
        self.initialized = True

    def _recover(self, embedding: NDArray[np.float32] | None, scan: PreparedScan | None) -> None:
        cfg = self.config.recovery
        n = int(round(cfg.inject_fraction * len(self.particles)))
        n_uniform = int(round(cfg.uniform_share * n))
        parts = [self.map.sample_free(n_uniform, self.rng)]
        if embedding is not None:
            parts.append(self.proposal_samples(embedding, n - n_uniform, scan))
        fresh = np.concatenate(parts)
        self.monitor.recovered(self.frame)
        if cfg.challenge_updates > 0 and self._mode_held():
            self.challenge = Challenge(fresh, candidate_groups(fresh, self.config.estimate), cfg)
            self.info.extra["challenge_started"] = 1.0
            return
        self.inject(fresh, cfg.inject_weight)
        self.info.recovered = True

    def inject(self, new_poses: NDArray[np.float64], weight_share: float | None = None) -> None:
        """:meth:`MclLocalizer.inject`, and the mode's semantic gap history starts again (the cloud changed)."""
        super().inject(new_poses, weight_share)
        self.monitor.mode_replaced()

    def _mode_held(self) -> bool:
        """Whether recovery candidates must challenge the mode rather than enter at once: the cloud
        has a tight mode with no competitor (``ConfidenceTracker.held``) and the scans do not reject
        it (the monitor's range health is not low). Deliberately laxer than ``converged``: a right
        mode the confidence has not confirmed yet is what an injection of half the cloud knocks off."""
        return self.confidence.held and not self.monitor.range_low

    def _settle_challenge(self) -> None:
        """Let the candidates under challenge in when they beat the mode (or the mode stopped being
        held meanwhile), drop them when their updates are over and they did not. A win does not count
        while the held mode fits the latest scan and the winning place fits it worse
        (``recovery.challenge_fit_margin``): a challenge that began while the mode was off, or
        across a stretch of scans the map does not explain at the right pose either, can sum more
        evidence for a wrong place than for a mode that has since settled where the scans say."""
        challenge = self.challenge
        if challenge is None:
            return
        self.info.extra["challenge_margin"] = challenge.margin
        held = self._mode_held()
        won = challenge.won
        if won and held:
            won = not challenge.fits_worse(
                self.config.recovery.challenge_fit_margin, self.config.estimate.min_range_health
            )
            self.info.extra["challenge_vetoed"] = float(not won)
        if won or not held:
            self.inject(challenge.poses)
            self.info.recovered = True
            self.challenge = None
        elif challenge.decided:
            self.challenge = None
        else:
            challenge.resample(self.rng)

    # ----------------------------------------------------------------- updates
    def _semantic_log_likelihood(
        self, semantic: SemanticObservation, embedding: NDArray[np.float32]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], SemanticQuery]:
        """(log L_sem^alpha, cosine at every particle, the query: its map-wide best cosine is searched
        for only when the recovery monitor asks for it)."""
        query = SemanticQuery(self.semantic_map, embedding)
        cosine = query.cosine(semantic.poses_at_capture(self.particles.poses))
        cfg = self.config.semantic
        return (cfg.alpha * cfg.temperature) * cosine, cosine, query

    def _mode_members(self) -> NDArray[np.bool_] | None:
        """Particles of the last estimate's mode (within eps in x, y and pi/4 in heading), or None
        when recovery is off or there is no estimate yet (nothing to recover from)."""
        estimate = self.last_estimate
        if not self.config.recovery.enabled or estimate is None or estimate.pose is None:
            return None
        poses = self.particles.poses
        near = (
            np.hypot(poses[:, 0] - estimate.pose[0], poses[:, 1] - estimate.pose[1]) <= self.config.estimate.dbscan_eps
        )
        near &= np.abs(angle_diff(poses[:, 2], estimate.pose[2])) <= np.pi / 4
        return near if near.any() else None

    def _semantic_log_likelihood_at(
        self, semantic: SemanticObservation, poses_at_capture: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``alpha * tau * cos(e_t, E_M(x))`` at capture-time poses (the weight's exponent)."""
        assert semantic.embedding is not None
        cfg = self.config.semantic
        return (cfg.alpha * cfg.temperature) * SemanticQuery(self.semantic_map, semantic.embedding).cosine(
            poses_at_capture
        )

    def _vetoed(self, estimate: Estimate) -> Estimate:
        """Not converged while, with recovery on (its monitor keeps the signal), the median semantic
        gap of the mode over the last ``recovery.window`` semantic updates exceeds
        ``recovery.semantic_drop``: another map cell explains the descriptions clearly better; nor
        while the mode is disputed (``SemanticRecoveryMonitor.mode_disputed``: the same over its last
        ``recovery.dispute_window`` updates, through the challenges it survived)."""
        if estimate.converged and (self.monitor.semantic_low or self.monitor.mode_disputed):
            return dataclasses.replace(estimate, converged=False)
        return estimate

    def _range_beta(self, scan: PreparedScan | None) -> float:
        cfg = self.config.semantic
        if scan is None or scan.n_judged == 0 or cfg.beta_before == cfg.beta_after:
            return cfg.beta_before if scan is not None else 0.0
        return cfg.beta_after if self._spread() < cfg.convergence_spread_m else cfg.beta_before

    def _spread(self) -> float:
        """sigma_t of the cloud as it is now (computed once per step, before the range update)."""
        if not np.isfinite(self.info.spread_m):
            self.info.spread_m = self.cloud_spread()
        return self.info.spread_m

    def _measure(self, scan: PreparedScan | None, semantic: SemanticObservation | None) -> None:
        self._observation = semantic
        try:
            self._measure_observation(scan, semantic)
        finally:
            self._observation = None

    def _measure_observation(self, scan: PreparedScan | None, semantic: SemanticObservation | None) -> None:
        embedding = semantic.embedding if semantic is not None and semantic.has_embedding else None
        range_ll: NDArray[np.float64] | None = None
        if semantic is not None and embedding is not None:
            if not self.initialized:
                self._seed(embedding, scan)
            log_sem, cosine, query = self._semantic_log_likelihood(semantic, embedding)
            mode = self._mode_members()
            if mode is not None:
                range_health = None
                if scan is not None and scan.n_judged:
                    range_ll = self.range_log_likelihood(scan)
                    range_health = float(np.max(self._judged_log_likelihood(scan, range_ll, mode))) / scan.n_judged
                self.monitor.observe(query.best_score - float(np.max(cosine[mode])), range_health)
                if self.challenge is not None:
                    scale = self.config.semantic.alpha * self.config.semantic.temperature
                    candidates = scale * query.cosine(semantic.poses_at_capture(self.challenge.poses))
                    self.challenge.add(candidates, log_sem[mode], self.particles.log_weights[mode], semantic=True)
            self.particles.add_log_likelihood(log_sem)
            self.info.semantic_update = True
            self.remember_observation(semantic)
        beta = self._range_beta(scan)
        self.info.range_beta = beta
        if beta > 0.0 and scan is not None and scan.n_judged:
            if range_ll is None:
                range_ll = self.range_log_likelihood(scan)
            self._challenge_range(scan, range_ll)
            self.particles.add_log_likelihood(
                capped_range_increment(range_ll, beta, self.config.semantic.range_log_cap)
            )
        self._settle_challenge()
        if embedding is not None and self.challenge is None and self.monitor.should_recover(self.frame):
            self._recover(embedding, scan)

    def _judged_log_likelihood(
        self, scan: PreparedScan, range_ll: NDArray[np.float64], mode: NDArray[np.bool_]
    ) -> NDArray[np.float64]:
        """The mode particles' range log likelihood on *every* beam: what judges a mode (its health, a
        challenge) must see the beams that beam skipping leaves out of the weights, or a wrong mode
        would look right by ignoring the beams that contradict it."""
        if self.beams_skipped(scan):
            return self.field.evaluate(self.particles.poses[mode], scan).log_likelihoods()
        return range_ll[mode]

    def _challenge_range(self, scan: PreparedScan, range_ll: NDArray[np.float64]) -> None:
        """The scan's (uncapped, tempered, every beam) log likelihood for the candidates under challenge and the mode."""
        mode = self._mode_members() if self.challenge is not None else None
        if self.challenge is None or mode is None:
            return
        beta = self.config.semantic.beta_after
        candidate_ll = self.field.evaluate(self.challenge.poses, scan).log_likelihoods()
        mode_ll = self._judged_log_likelihood(scan, range_ll, mode)
        self.challenge.record_fit(candidate_ll / scan.n_judged, float(np.max(mode_ll)) / scan.n_judged)
        self.challenge.add(beta * candidate_ll, beta * mode_ll, self.particles.log_weights[mode], semantic=False)


def make_localizer(
    method: str,
    occupancy_map: OccupancyMap,
    semantic_map: SemanticMapLike | None,
    config: Config,
    rng: np.random.Generator,
) -> MclLocalizer:
    """A ready localizer: ``"vlmgloc"``, ``"amcl"`` (no semantic map needed) or ``"fcs"``."""
    from vlmgloc.filter.baselines import AmclLocalizer, FcsLocalizer

    if method not in METHODS:
        raise LocalizationError(f"unknown localization method '{method}' (choose from {', '.join(METHODS)})")
    if method == Method.AMCL:
        return AmclLocalizer(occupancy_map, config, rng)
    if semantic_map is None:
        raise LocalizationError(f"method '{method}' needs a semantic map (build one with `vlmgloc build-map`)")
    if method == Method.FCS:
        if not semantic_map.class_names:
            raise LocalizationError("the semantic map has no FCS class vocabulary (class_names is empty)")
        return FcsLocalizer(occupancy_map, semantic_map, config, rng)
    return VlmGlocLocalizer(occupancy_map, semantic_map, config, rng)
