"""Backoff arithmetic, jitter from an explicit generator, Retry-After, bounded attempts, the rpm bucket."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.perception.vlm.base import PermanentVlmError, TransientVlmError, parse_retry_after
from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy, TokenBucket


def failing(times: int, then: str = "ok", error: Exception | None = None):
    calls = {"n": 0}

    def fn() -> str:
        calls["n"] += 1
        if calls["n"] <= times:
            raise error or TransientVlmError("HTTP 503", status=503)
        return then

    return fn, calls


def test_backoff_is_exponential_and_capped():
    policy = RetryPolicy(initial_delay_s=1.0, multiplier=2.0, max_delay_s=5.0)
    assert [policy.backoff_s(k) for k in range(1, 6)] == [1.0, 2.0, 4.0, 5.0, 5.0]
    assert policy.backoff_s(2, unit_draw=1.0) == pytest.approx(2.0 * (1 - policy.jitter))


def test_retry_after_raises_the_wait_but_is_capped():
    policy = RetryPolicy(initial_delay_s=1.0, max_retry_after_s=30.0)
    assert policy.delay_s(1, None, 12.0) == 12.0
    assert policy.delay_s(1, None, 0.2) == 1.0
    assert policy.delay_s(1, None, 1e6) == 30.0


def test_same_seed_same_waits_and_bounded_attempts():
    def run(seed: int) -> list[float]:
        waits: list[float] = []
        fn, calls = failing(10)
        with pytest.raises(TransientVlmError, match="after 4 attempt"):
            Retrier(RetryPolicy(max_attempts=4), np.random.default_rng(seed), sleep=waits.append).call(fn)
        assert calls["n"] == 4
        return waits

    assert run(7) == run(7)
    assert run(7) != run(8)
    assert all(0.5 * b <= w <= b for w, b in zip(run(7), [1.0, 2.0, 4.0]))


def test_success_after_transient_failures():
    waits: list[float] = []
    fn, calls = failing(2)
    retrier = Retrier(RetryPolicy(max_attempts=3), sleep=waits.append)
    assert retrier.call(fn) == "ok" and calls["n"] == 3 and waits == [1.0, 2.0] and retrier.retries == 2


def test_permanent_errors_are_not_retried():
    fn, calls = failing(5, error=PermanentVlmError("bad request", status=400))
    with pytest.raises(PermanentVlmError):
        Retrier(sleep=lambda s: None).call(fn)
    assert calls["n"] == 1


def test_bad_policy_is_a_config_error():
    with pytest.raises(ConfigError):
        RetryPolicy(max_attempts=0)
    with pytest.raises(ConfigError):
        RetryPolicy(jitter=2.0)


def test_parse_retry_after():
    assert parse_retry_after("3") == 3.0
    assert parse_retry_after(" 1.5 ") == 1.5
    assert parse_retry_after(None) is None
    assert parse_retry_after("soon") is None
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT") == 0.0


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0
        self.lock = threading.Lock()

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        with self.lock:
            self.now += seconds


def test_token_bucket_spaces_requests_at_the_rate():
    clock = FakeClock()
    bucket = TokenBucket(rpm=30, clock=clock, sleep=clock.sleep)
    waits = [bucket.acquire() for _ in range(4)]
    assert waits == pytest.approx([0.0, 2.0, 2.0, 2.0])
    clock.now += 10.0
    assert bucket.acquire() == 0.0


def test_token_bucket_books_slots_for_concurrent_callers():
    clock = FakeClock()
    bucket = TokenBucket(rpm=60, capacity=2, clock=lambda: 0.0, sleep=lambda s: None)
    assert [bucket._reserve() for _ in range(5)] == pytest.approx([0.0, 0.0, 1.0, 2.0, 3.0])
    with pytest.raises(ConfigError):
        TokenBucket(rpm=0, clock=clock)
