import threading

import numpy as np

from vlmgloc.filter.types import SemanticObservation
from vlmgloc.live.queue import InlinePerception, ThreadedPerception


def obs(stamp: float) -> SemanticObservation:
    return SemanticObservation(np.ones(4, dtype=np.float32) / 2, None, f"seen at {stamp}", stamp)


def test_inline_rate_limit_latency_and_latest_wins():
    q = InlinePerception(period_s=1.0, max_age_s=10.0, latency_s=0.5)
    assert q.submit(0.0, lambda: obs(0.0))
    assert not q.submit(0.4, lambda: obs(0.4))  # within the period
    assert q.submit(1.0, lambda: obs(1.0))
    assert q.take(0.3) is None  # not answered yet at bag time 0.3
    got = q.take(1.6)  # both answers ready: the newest wins
    assert got.capture_stamp == 1.0 and got.ready_stamp == 1.5
    assert q.counts.superseded == 1 and q.counts.rate_limited == 1 and q.take(2.0) is None


def test_inline_failures_and_stale_answers_are_counted():
    q = InlinePerception(period_s=0.0, max_age_s=2.0)
    assert q.submit(0.0, lambda: None)

    def boom():
        raise RuntimeError("server gone")

    assert q.submit(0.1, boom)
    assert q.counts.failed == 2 and "server gone" in q.counts.errors[-1]
    q.submit(1.0, lambda: obs(1.0))
    assert q.take(5.0) is None and q.counts.too_old == 1


def test_threaded_keeps_one_waiting_image_newest_first():
    release = threading.Event()
    q = ThreadedPerception(period_s=0.0, max_age_s=100.0, max_in_flight=1)
    started = []

    def job(stamp):
        def run():
            started.append(stamp)
            release.wait(5.0)
            return obs(stamp)

        return run

    try:
        for stamp in (0.0, 1.0, 2.0, 3.0):
            assert q.submit(stamp, job(stamp))
        assert q.counts.replaced_waiting == 2  # 1.0 and 2.0 were replaced by newer images
        release.set()
        assert q.wait_idle(5.0)
        assert started == [0.0, 3.0]
        got = q.take(10.0)
        assert got.capture_stamp == 3.0 and q.counts.superseded == 1
    finally:
        q.close()
    assert not q.submit(20.0, job(20.0))  # closed
