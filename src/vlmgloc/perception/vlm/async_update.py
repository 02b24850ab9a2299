"""Latency-tolerant semantic updates (beyond the paper): the VLM runs while the filter keeps going.

The paper blocks on each VLM call (23 s mean in the lab, Appendix B). Here the call runs in the
background and its answer is applied as a *delayed measurement*: the description is of the image
taken at capture time ``c``; by the time it arrives (now, ``t``) the robot has moved by the odometry
increment ``Δ = odom_c⁻¹ ⊕ odom_t`` (in the robot frame at capture). Each current particle ``x_t``
therefore stood at ``x_c = x_t ⊕ Δ⁻¹`` when the image was taken, so

- the semantic weight of particle ``i`` is ``L_sem(x_c,i)``, evaluated at its capture-time pose, and
- poses proposed from the description (the inverse semantic proposal seeds, which live at capture
  time) are carried forward to now as ``x_t = x_c ⊕ Δ``.

The odometry noise accumulated over ``Δ`` is already in the particles (they were propagated with
it); the pure functions below do the exact SE(2) bookkeeping. :class:`AsyncSemanticUpdater`
schedules the work: with ``latency_s`` set it simulates a fixed latency in data time (results
appear when the data clock passes ``capture + latency``, deterministic, for benchmarks on recorded
or simulated runs); without it, the work runs in a thread and results appear when done.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vlmgloc.errors import ConfigError
from vlmgloc.geometry import se2_compose, se2_inverse, se2_relative

__all__ = [
    "odometry_increment",
    "capture_time_poses",
    "carry_forward",
    "DelayedResult",
    "AsyncSemanticUpdater",
]

log = logging.getLogger(__name__)

T = TypeVar("T")


def odometry_increment(odom_at_capture: ArrayLike, odom_now: ArrayLike) -> NDArray[np.float64]:
    """``Δ = odom_c⁻¹ ⊕ odom_t``: the motion since capture, in the robot frame at capture (3,)."""
    return se2_relative(np.asarray(odom_at_capture, dtype=np.float64), np.asarray(odom_now, dtype=np.float64))


def capture_time_poses(poses_now: ArrayLike, increment: ArrayLike) -> NDArray[np.float64]:
    """``x_c = x_t ⊕ Δ⁻¹`` for every particle (N, 3): where each stood when the image was taken."""
    return se2_compose(np.asarray(poses_now, dtype=np.float64), se2_inverse(np.asarray(increment, dtype=np.float64)))


def carry_forward(poses_at_capture: ArrayLike, increment: ArrayLike) -> NDArray[np.float64]:
    """``x_t = x_c ⊕ Δ`` (N, 3): capture-time poses (proposal seeds) moved on to now."""
    return se2_compose(np.asarray(poses_at_capture, dtype=np.float64), np.asarray(increment, dtype=np.float64))


@dataclass(frozen=True)
class DelayedResult(Generic[T]):
    """A finished background job and what is needed to apply it now.

    Attributes:
        value: the job's result (e.g. a ``SemanticObservation``).
        capture_stamp: when the image was taken.
        ready_stamp: the data time at which the result was handed out.
        increment: ``Δ`` from capture to the frame passed to :meth:`AsyncSemanticUpdater.poll` (3,).
    """

    value: T
    capture_stamp: float
    ready_stamp: float
    increment: NDArray[np.float64]

    @property
    def delay_s(self) -> float:
        return self.ready_stamp - self.capture_stamp


@dataclass
class _Pending(Generic[T]):
    payload: Any
    stamp: float
    odom: NDArray[np.float64]
    future: Future[T] | None = None


class AsyncSemanticUpdater(Generic[T]):
    """Runs ``describe(payload)`` (VLM + encoder) off the filter's loop and hands results back with ``Δ``.

    Args:
        describe: payload (image, frame) -> result; may raise (the job is then dropped and logged).
        latency_s: simulate this latency in data time (None: run in a thread, real latency).
        max_in_flight: jobs at once; :meth:`submit` refuses more (the paper's one-at-a-time VLM).
        executor: where threaded jobs run (default: a private thread pool of ``max_in_flight``).
    """

    def __init__(
        self,
        describe: Callable[[Any], T],
        latency_s: float | None = None,
        max_in_flight: int = 1,
        executor: Executor | None = None,
    ):
        if latency_s is not None and latency_s < 0:
            raise ConfigError(f"simulated latency must be >= 0, got {latency_s}")
        if max_in_flight < 1:
            raise ConfigError(f"max_in_flight must be at least 1, got {max_in_flight}")
        self.describe = describe
        self.latency_s = latency_s
        self.max_in_flight = max_in_flight
        self._executor = executor
        self._own_executor = executor is None and latency_s is None
        self._pending: list[_Pending[T]] = []
        self.submitted = 0
        self.dropped = 0

    @property
    def in_flight(self) -> int:
        return len(self._pending)

    @property
    def busy(self) -> bool:
        return len(self._pending) >= self.max_in_flight

    def submit(self, payload: Any, stamp: float, odom: ArrayLike) -> bool:
        """Start a job for the frame captured at ``stamp`` with odometry ``odom``; False if busy."""
        if self.busy:
            return False
        job: _Pending[T] = _Pending(payload, float(stamp), np.asarray(odom, dtype=np.float64).copy())
        if self.latency_s is None:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=self.max_in_flight, thread_name_prefix="vlm-async")
            job.future = self._executor.submit(self.describe, payload)
        self._pending.append(job)
        self.submitted += 1
        return True

    def _ready(self, job: _Pending[T], stamp: float) -> bool:
        if self.latency_s is not None:
            return stamp >= job.stamp + self.latency_s - 1e-9
        return job.future is not None and job.future.done()

    def poll(self, stamp: float, odom_now: ArrayLike) -> list[DelayedResult[T]]:
        """Results ready at data time ``stamp``, oldest first, each with ``Δ`` up to ``odom_now``."""
        odom_now = np.asarray(odom_now, dtype=np.float64)
        ready: list[DelayedResult[T]] = []
        waiting: list[_Pending[T]] = []
        for job in self._pending:
            if not self._ready(job, stamp):
                waiting.append(job)
                continue
            try:
                value = self.describe(job.payload) if job.future is None else job.future.result()
            except Exception as error:  # a failed description is dropped; the filter goes on
                log.warning("semantic description of the frame at t=%.3f failed: %s", job.stamp, error)
                self.dropped += 1
                continue
            ready.append(DelayedResult(value, job.stamp, float(stamp), odometry_increment(job.odom, odom_now)))
        self._pending = waiting
        return ready

    def close(self) -> None:
        """Stop the private thread pool (pending threaded jobs are abandoned)."""
        if self._own_executor and self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None
        self._pending = []
