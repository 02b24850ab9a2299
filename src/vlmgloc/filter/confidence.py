"""Whether the filter may say it knows the pose: ``Estimate.converged`` with a history.

One step's cloud can tell whether its dominant mode is tight and alone
(:func:`vlmgloc.filter.estimate.estimate_from_particles`); it cannot tell whether that mode has
earned it. A freshly seeded cloud collapses onto one proposal candidate in a single resample, tight
and alone, before any scan has had a chance to contradict it; a cloud that has just jumped to a
new mode is in the same place. So the localizer's :class:`ConfidenceTracker` also asks that

* the mode has survived ``estimate.confirm_updates`` measurement updates in a row, tight and alone,
  without jumping (moving more than ``estimate.jump_m`` or pi/4 from where odometry carries it);
* the scans agree with the mode (``MclLocalizer._scan_agrees``: the range likelihood at the pose).

A jump or a disagreement restarts the confirmation; ``confirmed`` says whether the last update
confirmed the mode, ``held`` only that the cloud had a tight mode alone (1 without 2 and 3).
``alone_travel_m`` is the odometry distance the mode has been held without a jump (the scans' verdict
does not reset it): ``MclLocalizer._unclaimable`` withholds ``converged`` until it reaches
``estimate.min_alone_travel_m``; ``jumped`` says whether the last update's mode jumped. A localizer
may then still withdraw ``converged`` where its own evidence disagrees (``MclLocalizer._vetoed``: VLM-GLoc's semantic gap) without restarting the count.

This is the reliability estimate of als_ros (Akai, "Reliable Monte Carlo Localization for Mobile
Robots") reduced to what a particle filter can check without a trained classifier, plus the
semantic check it has no evidence for.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import EstimateConfig
from vlmgloc.filter.types import Estimate
from vlmgloc.geometry import angle_diff, se2_compose

__all__ = ["ConfidenceTracker"]


class ConfidenceTracker:
    """Counts the measurement updates a tight, single mode the scans agree with has survived without a jump."""

    def __init__(self, config: EstimateConfig):
        self.config = config
        self.streak = 0
        self.held = False
        self.confirmed = False
        self.jumped = False
        self.alone_travel_m = 0.0
        self._anchor: NDArray[np.float64] | None = None

    def update(
        self, estimate: Estimate, odom_increment: NDArray[np.float64] | None, measured: bool, agrees: bool
    ) -> Estimate:
        """``estimate`` with ``converged`` decided from this step and the ones before.

        Args:
            estimate: this step's estimate (``converged``: tight and alone in this cloud).
            odom_increment: the odometry increment since the last step in the robot frame, or None.
            measured: a measurement update (scan or semantics) reweighted the particles this step.
            agrees: the localizer's evidence agrees with the mode.
        """
        pose = estimate.pose
        self.held = pose is not None and estimate.converged
        jumped = False
        if self.held and self._anchor is not None:
            assert pose is not None
            expected = self._anchor if odom_increment is None else se2_compose(self._anchor, odom_increment)
            jumped = (
                float(np.hypot(*(pose[:2] - expected[:2]))) > self.config.jump_m
                or abs(float(angle_diff(pose[2], expected[2]))) > np.pi / 4
            )
        self.jumped = jumped
        if not self.held or jumped or self._anchor is None:
            self.alone_travel_m = 0.0
        elif odom_increment is not None:
            self.alone_travel_m += float(np.hypot(odom_increment[0], odom_increment[1]))
        if not self.held or not agrees:
            self.streak = 0
        elif self._anchor is not None:
            self.streak = 0 if jumped else self.streak + int(measured)
        else:
            self.streak = int(measured)
        self._anchor = None if pose is None else np.array(pose, dtype=np.float64)
        converged = estimate.converged and agrees and self.streak >= self.config.confirm_updates
        self.confirmed = converged
        return estimate if converged == estimate.converged else dataclasses.replace(estimate, converged=converged)
