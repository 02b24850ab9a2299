"""The transport-neutral live localizer: timestamped streams in, :class:`LivePose` out.

This is the one stepping loop of vlmgloc: the ROS node, ``localize-bag``, ``vlmgloc localize``, the
evaluation and the demo all drive it (recorded frames through ``vlmgloc.pipeline.replay_frames``, at
bag time, ``threaded=False``). Scans drive filter steps. Each scan takes the odometry interpolated
at its stamp; the filter steps only when the base moved ``update_min_d`` / ``update_min_a`` since the
last step (nav2 amcl's rule, one gate per method: ``config.gate``), when a semantic observation is
ready, or when :meth:`LiveLocalizer.nomotion_update` asked for one. Images go to the VLM through a
rate-limited, latest-wins queue (``vlmgloc.live.queue``) and their answers are applied at the next
scan with the filter's delayed-measurement correction: the likelihood is evaluated where each
particle stood at the image's capture stamp. Ready-made annotations follow the recorded-data rule
instead (every ``semantic.semantic_interval``-th one is applied, none is rate-limited away).

Every scan returns a :class:`LivePose` (also handed to observers added with
:meth:`LiveLocalizer.add_observer`), including scans that only carry the last answer along by
odometry. All public methods are thread-safe (one lock), so a ROS node may call them from its
callback threads.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.config import Config
from vlmgloc.errors import LocalizationError
from vlmgloc.filter.estimate import publishable
from vlmgloc.filter.types import Estimate, Localizer, SemanticObservation
from vlmgloc.filter.vlm_gloc import make_localizer
from vlmgloc.geometry import se2_compose, se2_inverse, se2_relative, wrap_angle
from vlmgloc.live.odometry_buffer import OdometryBuffer
from vlmgloc.live.plausible import check_initial_covariance
from vlmgloc.live.pose import LiveParams, LivePose, LiveState, covariance_3x3
from vlmgloc.live.queue import InlinePerception, PendingObservation, ThreadedPerception
from vlmgloc.maps import OccupancyMap

if TYPE_CHECKING:
    from vlmgloc.data import Scan
    from vlmgloc.filter.range_model import PreparedScan
    from vlmgloc.filter.semantic_model import SemanticMapLike
    from vlmgloc.live.front_end import Perceiver
    from vlmgloc.perception.vlm.base import ImageInput

__all__ = ["LiveLocalizer", "Observer"]

log = logging.getLogger(__name__)

Observer = Callable[[LivePose], None]
"""Called with every :class:`LivePose`, in the thread that delivered the scan."""

RELOCALIZE_AFTER_LOST_UPDATES = 20
"""Lost for this many filter updates in a row: the core starts global localization over by itself."""


class LiveLocalizer:
    """Global localization on live streams.

    Args:
        occupancy_map: the prior map.
        semantic_map: the semantic map (None for ``method="amcl"``).
        config: the resolved filter configuration.
        perceiver: a ``vlmgloc.live.Perceiver`` for :meth:`on_image` / :meth:`on_annotation`.
        params: the live loop's settings (``LiveParams``).
        threaded: run VLM requests on worker threads (a robot) instead of inline at bag time.
        clock: wall clock for the timing fields (``time.perf_counter``).
        seed: seed of the filter's generator (None: ``params.seed``); with ``threaded=False`` the same
            seed and inputs give the same poses.
    """

    def __init__(
        self,
        occupancy_map: OccupancyMap,
        semantic_map: SemanticMapLike | None,
        config: Config,
        perceiver: Perceiver | None = None,
        params: LiveParams | None = None,
        threaded: bool = False,
        clock: Callable[[], float] = time.perf_counter,
        seed: int | None = None,
    ):
        self.map = occupancy_map
        self.semantic_map = semantic_map
        self.config = config
        self.perceiver = perceiver
        self.params = params or LiveParams()
        self.clock = clock
        self.seed = self.params.seed if seed is None else int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.filter: Localizer = make_localizer(self.params.method, occupancy_map, semantic_map, config, self.rng)
        gate_d, gate_a = config.gate.for_method(self.params.method)
        self.update_min_d = gate_d if self.params.update_min_d is None else self.params.update_min_d
        self.update_min_a = gate_a if self.params.update_min_a is None else self.params.update_min_a
        self.annotations_offered = 0
        self.odometry = OdometryBuffer(self.params.odom_buffer_s)
        p = self.params
        self.perception: InlinePerception | ThreadedPerception = (
            ThreadedPerception(p.vlm_period_s, p.vlm_max_age_s, p.vlm_max_in_flight)
            if threaded
            else InlinePerception(p.vlm_period_s, p.vlm_max_age_s, p.vlm_latency_s)
        )
        self._lock = threading.RLock()
        self._observers: list[Observer] = []
        self.skipped_scans = 0
        self.relocalizations = 0
        self._lost_updates = 0
        self._restart()

    # ----------------------------------------------------------------- observers
    def add_observer(self, callback: Observer) -> Callable[[], None]:
        """Call ``callback(live_pose)`` after every scan; returns a function that removes it."""
        with self._lock:
            self._observers.append(callback)

        def remove() -> None:
            with self._lock:
                if callback in self._observers:
                    self._observers.remove(callback)

        return remove

    def _notify(self, pose: LivePose) -> None:
        for callback in list(self._observers):
            try:
                callback(pose)
            except Exception:  # an observer (a viewer, a logger) must not stop localization
                log.exception("live pose observer %r failed", callback)

    # ----------------------------------------------------------------- state
    def _restart(self) -> None:
        self._last_update_odom: NDArray[np.float64] | None = None
        self._force_update = False
        self._ever_converged = False
        self._recovering = False
        self._unconverged = 0
        self._state = LiveState.searching
        self._map_to_odom: NDArray[np.float64] | None = None
        self._last: LivePose | None = None
        self._step_pose: NDArray[np.float64] | None = None
        self._step_covariance: NDArray[np.float64] | None = None
        self._withheld: str | None = None
        self._scene_text = ""

    @property
    def state(self) -> LiveState:
        return self._state

    @property
    def last_pose(self) -> LivePose | None:
        """The newest :class:`LivePose` (None before the first scan)."""
        return self._last

    def particle_cloud(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Copies of the particles ``(N, 3)`` and their normalized weights ``(N,)``."""
        with self._lock:
            return self.filter.particles.poses.copy(), self.filter.particles.weights().copy()

    # ----------------------------------------------------------------- inputs
    def on_odometry(self, stamp: float, pose: ArrayLike) -> None:
        """One odometry pose ``[x, y, theta]`` of the base in the odometry frame at ``stamp`` (s)."""
        value = np.asarray(pose, dtype=np.float64).reshape(-1)
        if value.shape != (3,) or not np.all(np.isfinite(value)) or not math.isfinite(stamp):
            raise LocalizationError(f"odometry must be a finite stamp and [x, y, theta], got {stamp!r}, {pose!r}")
        with self._lock:
            if self.odometry.add(float(stamp), value):
                self.filter.forget_odometry()  # odometry restarted: no motion across the jump
                self._last_update_odom = None
                self.perception.clear()

    def on_image(
        self, stamp: float, image: ImageInput, depth: NDArray[np.float64] | None = None, key: str | None = None
    ) -> bool:
        """Offer one camera image (encoded bytes or PIL) captured at ``stamp``; False when rate-limited."""
        if self.perceiver is None:
            raise LocalizationError("on_image needs a perceiver (LiveLocalizer(..., perceiver=Perceiver(...)))")
        perceiver = self.perceiver
        return self.perception.submit(float(stamp), lambda: perceiver.describe(image, depth, float(stamp), key))

    def on_annotation(self, stamp: float, annotation: dict[str, Any]) -> bool:
        """Offer a ready-made annotation (the contract's ``annotation`` dict) of an image at ``stamp``.

        Recorded data's rule, the one ``vlmgloc localize`` and the evaluation apply: of the offered
        annotations every ``semantic.semantic_interval``-th is used (the 1st, 6th, 11th, ...; False
        for the others); ``vlm_period_s`` does not apply (no VLM request is made).
        """
        if self.perceiver is None:
            raise LocalizationError("on_annotation needs a perceiver to turn annotations into observations")
        perceiver = self.perceiver
        with self._lock:
            rank = self.annotations_offered
            self.annotations_offered += 1
        if rank % self.config.semantic.semantic_interval:
            return False
        job = lambda: perceiver.observation(annotation, float(stamp))  # noqa: E731
        return self.perception.submit(float(stamp), job, limit_rate=False)

    def on_observation(self, stamp: float, observation: SemanticObservation) -> bool:
        """Offer a finished semantic observation of an image captured at ``stamp`` (never rate-limited:
        the caller chose it, e.g. a recorded sequence's observation of ``SemanticObservationBuilder``)."""
        return self.perception.submit(float(stamp), lambda: observation, limit_rate=False)

    def set_initial_pose(self, pose: ArrayLike, covariance: ArrayLike, stamp: float | None = None) -> None:
        """Restart the cloud as a Gaussian around ``pose`` (``covariance``: 3x3, 9 or ROS 36 floats).

        Like AMCL's ``initialpose``: the semantic seeding of a fresh start is skipped, the state is
        ``searching`` until the cloud converges. ``stamp`` is when the pose held (default: the
        newest odometry); odometry since then moves the cloud at the next step.
        """
        mean = np.asarray(pose, dtype=np.float64).reshape(-1)
        if mean.shape != (3,) or not np.all(np.isfinite(mean)):
            raise LocalizationError(f"initial pose must be three finite numbers [x, y, theta], got {pose!r}")
        cov = covariance_3x3(covariance)
        check_initial_covariance(cov, self.map)
        with self._lock:
            odom = self.odometry.at(stamp, self.params.odom_tolerance_s) if stamp is not None else None
            latest = self.odometry.latest
            odom = odom if odom is not None else (latest[1] if latest else None)
            self.filter.initialize(mean, cov, odom)
            self._restart()
            self._force_update = True
            self._map_to_odom = None if odom is None else se2_compose(mean, se2_inverse(odom))

    def relocalize(self) -> None:
        """Forget the pose: particles uniform over free space again (AMCL's ``global_localization``)."""
        with self._lock:
            self.filter.reset(self.rng)
            self.perception.clear()
            self._restart()
            self._force_update = True

    def nomotion_update(self) -> None:
        """Make the next scan run a filter step even without motion (AMCL's ``request_nomotion_update``)."""
        with self._lock:
            self._force_update = True

    # ----------------------------------------------------------------- the step
    def _moved_enough(self, odom: NDArray[np.float64]) -> bool:
        if self._last_update_odom is None:
            return True
        delta = se2_relative(self._last_update_odom, odom)
        return bool(
            math.hypot(delta[0], delta[1]) >= self.update_min_d
            or abs(wrap_angle(odom[2] - self._last_update_odom[2])) >= self.update_min_a
        )

    def _semantic_at(self, pending: PendingObservation, odom: NDArray[np.float64]) -> SemanticObservation:
        """The pending observation with the capture-to-now odometry offset (None when taken now)."""
        observation = pending.observation
        at_capture = self.odometry.at(pending.capture_stamp, self.params.odom_tolerance_s)
        if at_capture is None:
            at_capture = odom  # captured before the odometry history began: taken as now
        offset = se2_relative(at_capture, odom)
        return SemanticObservation(
            observation.embedding,
            observation.class_vector,
            observation.text,
            pending.capture_stamp,
            capture_offset=None if np.allclose(offset, 0.0) else offset,
        )

    def on_scan(self, stamp: float, scan: Scan | PreparedScan | None) -> LivePose | None:
        """One range scan (a ``vlmgloc.data.Scan`` or ``PreparedScan``) at ``stamp``.

        ``scan=None`` is a step without a range measurement, under the same rule (motion gate, ready
        semantics): a frame of a recording with no scan, or a robot without a lidar, calls it at the
        camera's or the odometry's rate. Returns the :class:`LivePose` of this scan, or None when no
        odometry covers ``stamp`` (the scan is skipped and counted in ``skipped_scans``).
        """
        started = self.clock()
        stamp = float(stamp)
        with self._lock:
            odom = self.odometry.at(stamp, self.params.odom_tolerance_s)
            if odom is None:
                self.skipped_scans += 1
                if self.skipped_scans in (1, 10, 100) or self.skipped_scans % 1000 == 0:
                    log.warning(
                        "scan at %.3f s: no odometry at that time (%d scans skipped so far)", stamp, self.skipped_scans
                    )
                return None
            pending = self.perception.take(stamp)
            semantic = self._semantic_at(pending, odom) if pending is not None else None
            update = self._force_update or semantic is not None or self._moved_enough(odom)
            filter_s = 0.0
            estimate: Estimate | None = self.filter.last_estimate
            if update:
                prepared = self.filter.prepare_scan(scan) if scan is not None else None
                t0 = self.clock()
                estimate = self.filter.step(odom, prepared, semantic)
                filter_s = self.clock() - t0
                self._last_update_odom = odom
                self._force_update = False
                if semantic is not None:
                    self._scene_text = semantic.text
                self._advance_state(estimate)
                withheld = self._withheld_reason(estimate)
                self._relocalize_when_lost_too_long(estimate)
                self._withheld = withheld  # a restart for want of a usable mode keeps the step's reason
            live = self._answer(stamp, odom, estimate, update, semantic, pending, filter_s, started)
            self._last = live
        self._notify(live)
        return live

    def _advance_state(self, estimate: Estimate) -> None:
        recovered = bool(getattr(getattr(self.filter, "info", None), "recovered", False))
        if recovered and self._ever_converged:
            self._recovering = True
        if estimate.converged and not recovered:
            self._ever_converged = True
            self._recovering = False
            self._unconverged = 0
            self._state = LiveState.converged
            return
        self._unconverged += 1
        if not self._ever_converged:
            self._state = LiveState.searching
        elif self._recovering:
            self._state = LiveState.recovering
        elif self._unconverged >= self.params.lost_after_updates:
            self._state = LiveState.lost

    def _withheld_reason(self, estimate: Estimate) -> str | None:
        """Why the state this step set is not ``converged`` (``LivePose.withheld``): the filter's first
        check that said no (``StepInfo.withheld``), or ``recovered`` for a converged estimate of a step
        that re-injected particles; None while converged."""
        if self._state is LiveState.converged:
            return None
        if estimate.converged:
            return "recovered"
        return getattr(getattr(self.filter, "info", None), "withheld", None)

    def _relocalize_when_lost_too_long(self, estimate: Estimate) -> None:
        """``lost`` recovers by itself: after :data:`RELOCALIZE_AFTER_LOST_UPDATES` updates lost with
        no usable mode (no pose, a spread wider than ``estimate.converged_spread_m``, or a pose outside
        the map's free space) the particles are spread over the free space again (as :meth:`relocalize`,
        counted in ``relocalizations``). A tight mode in free space that is merely not confirmed is left
        to the filter's own recovery: wiping it would throw away a pose that may well be right."""
        no_usable_mode = (
            estimate.pose is None
            or not estimate.spread_m < self.config.estimate.converged_spread_m
            or not bool(self.map.is_free(np.asarray(estimate.pose[:2], dtype=np.float64)[None, :])[0])
        )
        self._lost_updates = self._lost_updates + 1 if self._state is LiveState.lost and no_usable_mode else 0
        if self._lost_updates < RELOCALIZE_AFTER_LOST_UPDATES:
            return
        log.warning("lost for %d filter updates: starting global localization over", self._lost_updates)
        self.filter.reset(self.rng)
        self._restart()
        self._force_update = True
        self._lost_updates = 0
        self.relocalizations += 1

    def _answer(
        self,
        stamp: float,
        odom: NDArray[np.float64],
        estimate: Estimate | None,
        updated: bool,
        semantic: SemanticObservation | None,
        pending: PendingObservation | None,
        filter_s: float,
        started: float,
    ) -> LivePose:
        pose: NDArray[np.float64] | None
        covariance: NDArray[np.float64] | None
        if updated:
            shown = estimate is not None and publishable(estimate, self.config.estimate)
            pose = np.asarray(estimate.pose, dtype=np.float64) if shown and estimate is not None else None
            covariance = None if pose is None or estimate is None else estimate.covariance
            self._step_pose, self._step_covariance = pose, covariance
            if pose is not None and self._state is LiveState.converged:
                self._map_to_odom = se2_compose(pose, se2_inverse(odom))
        else:
            pose, covariance = self._step_pose, self._step_covariance
            if pose is not None and self._last_update_odom is not None:
                pose = se2_compose(pose, se2_relative(self._last_update_odom, odom))  # carried along by odometry
        return LivePose(
            stamp=stamp,
            pose=pose,
            covariance=covariance,
            state=self._state,
            map_to_odom=None if self._map_to_odom is None else self._map_to_odom.copy(),
            odom=odom.copy(),
            mode_weight=float(estimate.mode_weight) if estimate is not None else 0.0,
            spread_m=float(estimate.spread_m) if estimate is not None else math.inf,
            n_particles=len(self.filter.particles),
            updated=updated,
            scene_text=self._scene_text,
            withheld=self._withheld,
            semantic_applied=semantic is not None,
            semantic_delay_s=stamp - pending.capture_stamp if pending is not None else math.nan,
            filter_s=filter_s,
            total_s=self.clock() - started,
        )

    def close(self) -> None:
        """Stop the VLM workers (a running request finishes, its answer is dropped)."""
        self.perception.close()
