"""The baselines on the same MCL infrastructure (Section 5).

* AMCL: odometry + range only, uniform start, beta = 1 with ROS amcl's beam combination
  (``amcl.aggregation``: ``1 + sum p^3`` by default, or the product of beams), a range update at
  every step, and Augmented MCL uniform injection when recovery is on and both ``amcl.alpha_*``
  rates are above 0. Nav2's update_min_d / update_min_a is the live core's motion gate
  (``gate.amcl_update_min_d`` / ``_a``): the loop steps AMCL only after that much travel or turning
  (``vlmgloc.live``).
* FCS-MCL (ShelfAware-style fixed-class semantic MCL): uniform start (no text to seed from), the
  class-vector likelihood of :func:`vlmgloc.filter.semantic_model.class_vector_log_likelihood` on
  semantic frames, and the range model with its own schedule: ``fcs.beta_before`` until the cloud's
  spread falls below ``fcs.convergence_spread_m``, then ``fcs.beta_after``, capped by
  ``fcs.range_log_cap``.

The stock (paper operating point) settings of both are in :mod:`vlmgloc.eval.ablations`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.mcl import MclLocalizer, capped_range_increment
from vlmgloc.filter.range_model import PreparedScan
from vlmgloc.filter.recovery import AugmentedMclMonitor
from vlmgloc.filter.semantic_model import SemanticMapLike, class_vector_log_likelihood
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.maps import OccupancyMap

__all__ = ["AmclLocalizer", "FcsLocalizer"]


class AmclLocalizer(MclLocalizer):
    """AMCL: the likelihood field with beta = 1, uniform initialization over free space."""

    scores_no_returns = False  # nav2 amcl's likelihood field skips max-range beams

    def _reset_state(self) -> None:
        self.monitor = AugmentedMclMonitor(self.config.amcl, self.config.recovery.enabled)

    def _measure(self, scan: PreparedScan | None, semantic: SemanticObservation | None) -> None:
        if scan is None or scan.n_beams == 0:
            return
        cubed = self.config.amcl.aggregation == "cubed_sum"
        result = self.scan_likelihood(self.particles.poses, scan, log_likelihood=not cubed, amcl_weight=cubed)
        log_l = np.log(result.amcl_weights()) if cubed else result.log_likelihoods()
        if self.monitor.enabled and result.n_beams:
            # Geometric-mean beam likelihood per particle, so w_slow/w_fast do not depend on the beam count.
            if cubed:
                per_beam = ((result.amcl_weights() - 1.0) / result.n_beams) ** (1.0 / 3.0)
            else:
                per_beam = np.exp(result.log_likelihoods() / result.n_beams)
            self.monitor.observe(float(self.particles.weights() @ per_beam))
        self.particles.add_log_likelihood(log_l)
        self.info.range_beta = 1.0

    def _injection_probability(self) -> float:
        return self.monitor.injection_probability


class FcsLocalizer(MclLocalizer):
    """FCS-MCL: fixed-class vectors (count, mean distance, mean relative angle) per pose."""

    def __init__(
        self, occupancy_map: OccupancyMap, semantic_map: SemanticMapLike, config: Config, rng: np.random.Generator
    ):
        self.semantic_map = semantic_map
        super().__init__(occupancy_map, config, rng)

    def _semantic_log_likelihood_at(
        self, semantic: SemanticObservation, poses_at_capture: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The class-vector log likelihood FCS-MCL weighs by, at capture-time poses."""
        assert semantic.class_vector is not None
        query = np.asarray(semantic.class_vector, dtype=np.float64)
        return class_vector_log_likelihood(query, self.semantic_map.class_vectors_at(poses_at_capture), self.config.fcs)

    def _measure(self, scan: PreparedScan | None, semantic: SemanticObservation | None) -> None:
        if semantic is not None and semantic.class_vector is not None:
            query = np.asarray(semantic.class_vector, dtype=np.float64)
            n_classes = len(self.semantic_map.class_names)
            if query.shape != (n_classes, 3):
                raise LocalizationError(
                    f"class vector has shape {query.shape}, the semantic map has {n_classes} classes x 3"
                )
            self.particles.add_log_likelihood(
                self._semantic_log_likelihood_at(semantic, semantic.poses_at_capture(self.particles.poses))
            )
            self.info.semantic_update = True
            self.remember_observation(semantic)
        cfg = self.config.fcs
        if scan is None or scan.n_judged == 0 or cfg.beta_before == cfg.beta_after == 0.0:
            return
        spread = self.cloud_spread()
        self.info.spread_m = spread
        beta = cfg.beta_after if spread < cfg.convergence_spread_m else cfg.beta_before
        self.info.range_beta = beta
        if beta > 0.0:
            self.particles.add_log_likelihood(
                capped_range_increment(self.range_log_likelihood(scan), beta, cfg.range_log_cap)
            )
