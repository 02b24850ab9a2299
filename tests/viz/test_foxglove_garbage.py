"""A Foxglove client sending garbage frames gets a few ERROR lines per kind into the log, not one per frame, and the
server keeps serving."""

from __future__ import annotations

import asyncio
import json
import logging

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from tests.viz.steps import small_map  # noqa: E402
from vlmgloc.viz.foxglove_live import FoxglovePublisher, SimilarMessagesFilter  # noqa: E402

N_GARBAGE = 200


async def send_garbage(url: str) -> int:
    """Send N_GARBAGE bad frames of two kinds; returns the error statuses the server sent back (all of them)."""
    statuses = 0
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5) as ws:
        for i in range(N_GARBAGE):
            await ws.send(b"\x01" + i.to_bytes(4, "little") + b"garbage" if i % 2 else "{not json")
        while statuses < N_GARBAGE:
            message = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(message, str) and json.loads(message).get("op") == "status":
                statuses += 1
    return statuses


def test_garbage_frames_are_logged_a_few_times_per_kind_and_the_server_goes_on(caplog):
    caplog.set_level(logging.INFO)
    with FoxglovePublisher(small_map(), port=0) as publisher:
        assert asyncio.run(send_garbage(publisher.url)) == N_GARBAGE  # every frame was handled (and answered)
        errors = [r for r in caplog.records if r.levelno >= logging.ERROR and r.name.startswith("foxglove")]
        assert 2 <= len(errors) <= 6  # two kinds, at most three lines each in 10 s
        assert asyncio.run(send_garbage(publisher.url)) == N_GARBAGE  # still serving


def test_the_filter_lets_a_burst_through_per_window_and_counts_what_it_held_back():
    now = [0.0]
    limit = SimilarMessagesFilter(burst=2, window_s=10.0, clock=lambda: now[0])

    def record(message: str) -> logging.LogRecord:
        return logging.LogRecord("foxglove", logging.ERROR, __file__, 1, message, None, None)

    passed = [limit.filter(record(f"Invalid message from 127.0.0.1:{5000 + i}: bad")) for i in range(10)]
    assert passed == [True, True] + [False] * 8
    assert limit.filter(record("another kind of message"))
    now[0] = 11.0
    late = record("Invalid message from 127.0.0.1:6000: bad")
    assert limit.filter(late) and "(8 similar messages held back)" in late.getMessage()
