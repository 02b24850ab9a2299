"""The VLM side of the live loop: images in at sensor rate, observations out when ready.

Both queues rate-limit images by their own stamps (at most one per ``vlm_period_s``; work that costs
no VLM request, a ready-made annotation or observation, is offered with ``limit_rate=False``) and
hand the filter the newest ready observation (older ready ones are superseded: latest wins).
An image stamped before the last one accepted is rate-limited like any other (cameras deliver
out of order); only a jump back of more than ``TIME_JUMP_BACK_S`` (a bag loop, a simulator reset)
starts the limit over. An image whose stamp is not a number is refused with a warning (counted in
``bad_stamps``).

* :class:`InlinePerception` runs each job at once, in the caller's thread, and makes its answer
  usable ``vlm_latency_s`` after the capture stamp: bag time, deterministic (``localize-bag``, tests).
* :class:`ThreadedPerception` runs jobs on ``vlm_max_in_flight`` worker threads; while all are busy
  the newest image waits in a single slot (an older waiting one is dropped). Answers are usable as
  soon as they arrive (wall clock: a robot).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from vlmgloc.filter.types import SemanticObservation
from vlmgloc.live.odometry_buffer import TIME_JUMP_BACK_S

__all__ = ["PendingObservation", "PerceptionCounts", "InlinePerception", "ThreadedPerception", "Job"]

log = logging.getLogger(__name__)

Job = Callable[[], SemanticObservation | None]
"""Work for one image: returns its observation, or None when the VLM gave nothing usable."""


@dataclass(frozen=True)
class PendingObservation:
    """An answered image: its capture stamp, the observation, and the stamp from which it may be applied."""

    capture_stamp: float
    observation: SemanticObservation
    ready_stamp: float = -math.inf


@dataclass
class PerceptionCounts:
    """What happened to the images offered to the queue."""

    offered: int = 0
    rate_limited: int = 0
    replaced_waiting: int = 0
    submitted: int = 0
    failed: int = 0
    superseded: int = 0
    too_old: int = 0
    applied: int = 0
    bad_stamps: int = 0
    errors: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in self.__dict__.items() if isinstance(v, int)}


class _RateLimitedQueue:
    def __init__(self, period_s: float, max_age_s: float):
        self.period_s = float(period_s)
        self.max_age_s = float(max_age_s)
        self.counts = PerceptionCounts()
        self._last_accepted = -math.inf
        self._ready: list[PendingObservation] = []
        self._lock = threading.Lock()

    def _accept(self, stamp: float, limit_rate: bool = True) -> bool:
        self.counts.offered += 1
        if not math.isfinite(stamp):
            self.counts.bad_stamps += 1
            if self.counts.bad_stamps in (1, 10, 100) or self.counts.bad_stamps % 1000 == 0:
                log.warning("image stamped %s: ignored (%d such images so far)", stamp, self.counts.bad_stamps)
            return False
        if not limit_rate:
            return True
        if stamp < self._last_accepted - TIME_JUMP_BACK_S:  # time restarted: start the rate limit over
            self._last_accepted = -math.inf
        if stamp - self._last_accepted < self.period_s:
            self.counts.rate_limited += 1
            return False
        self._last_accepted = stamp
        return True

    def _finish(self, stamp: float, job: Job, ready_stamp: float) -> None:
        try:
            observation = job()
        except Exception as error:  # a failing VLM call must never stop the localizer
            log.warning("VLM job for the image at %.3f s failed: %s", stamp, error)
            observation = None
            with self._lock:
                self.counts.errors.append(f"{type(error).__name__}: {error}")
                del self.counts.errors[:-10]
        with self._lock:
            if observation is None:
                self.counts.failed += 1
            else:
                self._ready.append(PendingObservation(stamp, observation, ready_stamp))

    def take(self, now: float) -> PendingObservation | None:
        """The newest answer usable at ``now`` (sensor time), or None; older usable ones are dropped."""
        with self._lock:
            usable = [p for p in self._ready if p.ready_stamp <= now]
            if not usable:
                return None
            self._ready = [p for p in self._ready if p.ready_stamp > now]
        usable.sort(key=lambda p: p.capture_stamp)
        newest = usable[-1]
        self.counts.superseded += len(usable) - 1
        if now - newest.capture_stamp > self.max_age_s or newest.capture_stamp > now + 1e-9:
            self.counts.too_old += 1
            return None
        self.counts.applied += 1
        return newest

    def clear(self) -> None:
        with self._lock:
            self._ready.clear()
            self._last_accepted = -math.inf

    def close(self) -> None:
        """Stop accepting work (nothing to release for the inline queue)."""


class InlinePerception(_RateLimitedQueue):
    """Runs jobs in the caller's thread; answers are usable ``latency_s`` after capture (bag time)."""

    def __init__(self, period_s: float, max_age_s: float, latency_s: float = 0.0):
        super().__init__(period_s, max_age_s)
        self.latency_s = float(latency_s)

    def submit(self, stamp: float, job: Job, limit_rate: bool = True) -> bool:
        """Run ``job`` for the image captured at ``stamp`` unless rate-limited; True when run."""
        if not self._accept(stamp, limit_rate):
            return False
        self.counts.submitted += 1
        self._finish(stamp, job, stamp + self.latency_s)
        return True


class ThreadedPerception(_RateLimitedQueue):
    """Runs jobs on worker threads (at most ``max_in_flight`` at once, the newest image waiting)."""

    def __init__(self, period_s: float, max_age_s: float, max_in_flight: int = 1):
        super().__init__(period_s, max_age_s)
        self.max_in_flight = int(max_in_flight)
        self._pool = ThreadPoolExecutor(max_workers=self.max_in_flight, thread_name_prefix="vlmgloc-vlm")
        self._in_flight = 0
        self._waiting: tuple[float, Job] | None = None
        self._closed = False

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._in_flight

    def submit(self, stamp: float, job: Job, limit_rate: bool = True) -> bool:
        """Queue ``job`` for the image captured at ``stamp``; False when rate-limited or closed."""
        with self._lock:
            if self._closed or not self._accept(stamp, limit_rate):
                return False
            if self._in_flight >= self.max_in_flight:
                if self._waiting is not None:
                    self.counts.replaced_waiting += 1
                self._waiting = (stamp, job)
                return True
            self._start(stamp, job)
        return True

    def _start(self, stamp: float, job: Job) -> None:
        """Start a job (the lock is held by the caller)."""
        self._in_flight += 1
        self.counts.submitted += 1
        self._pool.submit(self._run, stamp, job)

    def _run(self, stamp: float, job: Job) -> None:
        try:
            self._finish(stamp, job, -math.inf)
        finally:
            with self._lock:
                self._in_flight -= 1
                if self._waiting is not None and not self._closed:
                    waiting, self._waiting = self._waiting, None
                    self._start(*waiting)

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """Block until no job runs or waits (tests, end of a replay); False on timeout."""
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._in_flight == 0 and self._waiting is None:
                    return True
            time.sleep(0.005)
        return False

    def clear(self) -> None:
        with self._lock:
            self._waiting = None
        super().clear()

    def close(self) -> None:
        """Drop the waiting image and let running requests finish (their answers are discarded)."""
        with self._lock:
            self._closed = True
            self._waiting = None
        self._pool.shutdown(wait=False, cancel_futures=True)
