"""The types that cross the filter's boundary: observations in, estimates out, the Localizer protocol.

They live apart from the localizers so the pipeline, the evaluation runner and a robot driver can
import them without pulling in any filter machinery; ``vlmgloc.filter.vlm_gloc`` re-exports them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vlmgloc.geometry import se2_compose, se2_inverse

if TYPE_CHECKING:
    from vlmgloc.filter.particles import ParticleSet
    from vlmgloc.filter.range_model import PreparedScan

__all__ = ["SemanticObservation", "Estimate", "Localizer"]


@dataclass(frozen=True)
class SemanticObservation:
    """What the perception front end saw in one frame, ready for the filter.

    Attributes:
        embedding: (384,) L2-normalized query embedding of the scene string, or None (FCS-only
            observations, or nothing usable). A zero vector (empty scene) carries no information.
        class_vector: (C, 3) per-class (count, mean distance m, mean relative angle rad) in the
            semantic map's ``class_names`` order, or None.
        text: the scene string that was encoded ("" for nothing visible).
        stamp: the frame time (seconds).
        capture_offset: for a description that arrives late (asynchronous VLM), the odometry
            increment ``Δ = odom_capture⁻¹ ⊕ odom_now`` from the image's capture to the frame it is
            applied at; the likelihood is then evaluated where each particle stood at capture
            (``x ⊕ Δ⁻¹``) and proposal seeds are carried forward (``x_c ⊕ Δ``). None: taken now.
    """

    embedding: NDArray[np.float32] | None
    class_vector: NDArray[np.float64] | None
    text: str
    stamp: float
    capture_offset: NDArray[np.float64] | None = None

    def poses_at_capture(self, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """Particle poses (N, 3) moved back to the image's capture time (unchanged when not delayed)."""
        if self.capture_offset is None:
            return poses
        return se2_compose(poses, se2_inverse(np.asarray(self.capture_offset, dtype=np.float64)))

    def carried_forward(self, poses_at_capture: NDArray[np.float64]) -> NDArray[np.float64]:
        """Capture-time poses (proposal seeds) moved on to now (unchanged when not delayed)."""
        if self.capture_offset is None or not len(poses_at_capture):
            return poses_at_capture
        return se2_compose(poses_at_capture, np.asarray(self.capture_offset, dtype=np.float64))

    @property
    def has_embedding(self) -> bool:
        """True when the embedding exists and is not the zero vector of an empty scene."""
        return self.embedding is not None and bool(np.any(self.embedding))


@dataclass(frozen=True)
class Estimate:
    """The filter's answer after one step.

    Attributes:
        pose: (3,) ``[x, y, theta]`` of the dominant particle mode, or None while no mode holds
            ``estimate.min_mode_weight`` of the weight.
        spread_m: weighted RMS distance (m) of the mode's particles from its mean (inf without a mode).
        converged: True when the evidence supports this one pose: the mode is tight
            (``estimate.converged_spread_m``), no competing mode holds more than
            ``estimate.max_competing_ratio`` of its weight, and (from a localizer) the mode has
            survived ``estimate.confirm_updates`` measurement updates in a row without jumping,
            with its scan and semantic evidence agreeing (``vlmgloc.filter.confidence``).
        n_particles: particles in the filter after this step.
        mode_weight: share of the total weight in the dominant mode (0..1).
        covariance: (3, 3) covariance the localizer claims for ``pose`` over ``(x, y, theta)``
            (``vlmgloc.filter.covariance``): it spans the competing modes too, or None without a pose.
        competing_weight: share of the total weight in the heaviest other mode (0 when there is none).
    """

    pose: NDArray[np.float64] | None
    spread_m: float
    converged: bool
    n_particles: int
    mode_weight: float
    covariance: NDArray[np.float64] | None = None
    competing_weight: float = 0.0


@runtime_checkable
class Localizer(Protocol):
    """A global localizer fed one frame at a time (recorded data, simulator or robot driver).

    This is all the live core (``vlmgloc.live.LiveLocalizer``) uses of a localizer.
    """

    @property
    def particles(self) -> ParticleSet:
        """The particle cloud (read it; only the localizer changes it)."""
        ...

    @property
    def last_estimate(self) -> Estimate | None:
        """The estimate of the last step (None before the first)."""
        ...

    def reset(self, rng: np.random.Generator) -> None:
        """Forget everything: particles uniform over free space again, drawn from ``rng``."""
        ...

    def initialize(
        self, pose: NDArray[np.float64], covariance: NDArray[np.float64], odom: NDArray[np.float64] | None = None
    ) -> None:
        """Start over from a given pose (AMCL's ``initialpose``): particles drawn from the Gaussian
        ``N(pose, covariance)`` (3x3, positive semi-definite) with the localizer's generator, no
        global seeding; ``odom`` is the odometry pose at which ``pose`` held (None: the next step's)."""
        ...

    def forget_odometry(self) -> None:
        """Odometry restarted: the next step moves nothing (no motion across the jump)."""
        ...

    def prepare_scan(self, scan: object | None) -> PreparedScan | None:
        """The scan in the form ``step`` evaluates (a beam subsample), made outside the timed step."""
        ...

    def step(
        self, odom: NDArray[np.float64], scan: object | None = None, semantic: SemanticObservation | None = None
    ) -> Estimate:
        """Advance by one frame.

        Args:
            odom: (3,) raw odometry pose of this frame (only increments between frames matter;
                the first frame after ``reset`` moves nothing).
            scan: a ``vlmgloc.data.Scan`` or a ``vlmgloc.filter.range_model.PreparedScan``, or None.
            semantic: this frame's semantic observation, or None.
        """
        ...
