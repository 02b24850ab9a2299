"""Bounded retries with exponential backoff and jitter, and a requests-per-minute token bucket.

One retry layer for every back end (the SDKs' own retries are switched off, so attempts never
multiply): a :class:`~vlmgloc.perception.vlm.base.TransientVlmError` (429, 5xx, timeout, dropped
connection) is retried up to ``max_attempts`` times in all; the wait before retry ``k`` is
``min(max_delay, initial_delay * multiplier**(k-1))`` shrunk by a random jitter factor drawn from
an explicit ``np.random.Generator`` (no generator: no jitter, fully deterministic), and never
shorter than the server's ``Retry-After``. A ``Retry-After`` longer than ``max_retry_after_s`` (the
CLI sets it to the user's ``--timeout``) is not waited for at all: the request fails at once, so
a server asking for 99999 s never stalls a run. A :class:`PermanentVlmError` is raised at once, and
after :meth:`Retrier.cancel` (Ctrl-C) no wait or retry happens.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from vlmgloc.errors import ConfigError
from vlmgloc.perception.vlm.base import TransientVlmError

__all__ = ["RetryPolicy", "Retrier", "TokenBucket"]

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how patiently to retry transient failures.

    Attributes:
        max_attempts: attempts in all, the first included (1 = never retry).
        initial_delay_s: wait before the first retry.
        max_delay_s: cap on the exponential wait.
        multiplier: growth of the wait per retry.
        jitter: the wait is multiplied by ``1 - jitter * u``, ``u ~ U(0, 1)`` (0 = none).
        max_retry_after_s: a server's ``Retry-After`` is honoured up to this many seconds; a longer one
            fails the request at once instead of waiting.
    """

    max_attempts: int = 5
    initial_delay_s: float = 1.0
    max_delay_s: float = 60.0
    multiplier: float = 2.0
    jitter: float = 0.5
    max_retry_after_s: float = 300.0

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ConfigError(f"retry max_attempts must be at least 1, got {self.max_attempts}")
        if self.initial_delay_s < 0 or self.max_delay_s < 0 or self.multiplier < 1.0:
            raise ConfigError("retry delays must be >= 0 and the multiplier >= 1")
        if not 0.0 <= self.jitter <= 1.0:
            raise ConfigError(f"retry jitter must lie in [0, 1], got {self.jitter}")

    def backoff_s(self, retry: int, unit_draw: float | None = None) -> float:
        """Wait before retry number ``retry`` (1-based) given a U(0, 1) draw (None: no jitter)."""
        base = min(self.max_delay_s, self.initial_delay_s * self.multiplier ** (retry - 1))
        if unit_draw is None:
            return base
        return base * (1.0 - self.jitter * unit_draw)

    def delay_s(self, retry: int, unit_draw: float | None, retry_after_s: float | None) -> float:
        """The backoff, raised to the server's ``Retry-After`` (capped) where it sent one."""
        wait = self.backoff_s(retry, unit_draw)
        if retry_after_s is not None:
            wait = max(wait, min(retry_after_s, self.max_retry_after_s))
        return wait


class Retrier:
    """Runs a call under a :class:`RetryPolicy`; thread-safe (the jitter draws are serialized).

    Args:
        policy: the retry policy.
        rng: jitter source; None makes every wait the plain exponential backoff.
        sleep: how to wait (tests pass a recorder instead of ``time.sleep``).
    """

    def __init__(
        self,
        policy: RetryPolicy | None = None,
        rng: np.random.Generator | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.policy = policy or RetryPolicy()
        self.rng = rng
        self.sleep = sleep
        self._lock = threading.Lock()
        self.retries = 0
        self.cancelled = threading.Event()

    def cancel(self) -> None:
        """No further retry; a wait in progress ends at once (Ctrl-C)."""
        self.cancelled.set()

    def _draw(self) -> float | None:
        if self.rng is None:
            return None
        with self._lock:
            return float(self.rng.random())

    def _wait(self, seconds: float) -> None:
        if self.sleep is time.sleep:  # the real clock: a cancel ends the wait at once
            self.cancelled.wait(seconds)
        else:
            self.sleep(seconds)

    def call(self, fn: Callable[[], T], what: str = "VLM request") -> T:
        """``fn()``, retried on :class:`TransientVlmError`; the last one is raised when attempts run out."""
        attempt = 1
        while True:
            try:
                return fn()
            except TransientVlmError as error:
                asked = error.retry_after_s
                if asked is not None and asked > self.policy.max_retry_after_s:
                    raise TransientVlmError(
                        f"{what} failed: the server asked to wait {asked:.0f} s before retrying, more than the "
                        f"{self.policy.max_retry_after_s:g} s allowed: {error.message}",
                        status=error.status,
                        retry_after_s=asked,
                    ) from None
                if attempt >= self.policy.max_attempts or self.cancelled.is_set():
                    raise TransientVlmError(
                        f"{what} failed after {attempt} attempt(s): {error.message}",
                        status=error.status,
                        retry_after_s=error.retry_after_s,
                    ) from None
                wait = self.policy.delay_s(attempt, self._draw(), error.retry_after_s)
                log.info(
                    "%s: %s; retry %d/%d in %.1f s", what, error.message, attempt, self.policy.max_attempts - 1, wait
                )
                with self._lock:
                    self.retries += 1
                self._wait(wait)
                if self.cancelled.is_set():
                    raise TransientVlmError(f"{what} cancelled: {error.message}", status=error.status) from None
                attempt += 1


class TokenBucket:
    """A requests-per-minute limit shared by worker threads.

    Tokens refill continuously at ``rpm / 60`` per second up to ``capacity``; :meth:`acquire` takes
    one, waiting as long as needed. ``capacity=1`` spreads requests evenly (no bursts).
    """

    def __init__(
        self,
        rpm: float,
        capacity: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not rpm > 0:
            raise ConfigError(f"requests per minute must be positive, got {rpm}")
        if capacity < 1.0:
            raise ConfigError(f"token bucket capacity must be at least 1, got {capacity}")
        self.rate_per_s = rpm / 60.0
        self.capacity = float(capacity)
        self.clock = clock
        self.sleep = sleep
        self._tokens = float(capacity)
        self._stamp = clock()
        self._lock = threading.Lock()

    def _reserve(self) -> float:
        """Take a token now if there is one (return 0) or book the next one (return the wait)."""
        with self._lock:
            now = self.clock()
            self._tokens = min(self.capacity, self._tokens + (now - self._stamp) * self.rate_per_s)
            self._stamp = now
            self._tokens -= 1.0
            if self._tokens >= 0.0:
                return 0.0
            return -self._tokens / self.rate_per_s

    def acquire(self) -> float:
        """Block until this caller may send a request; returns the seconds waited."""
        wait = self._reserve()
        if wait > 0.0:
            self.sleep(wait)
        return wait
