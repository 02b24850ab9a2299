"""Every VLM request is a DEBUG line, not an INFO line; INFO gets one summary per SUMMARY_PERIOD_S."""

from __future__ import annotations

import logging
import time

from tests.perception.vlm.fake_servers import GROCERY_ANSWER, Reply, ScriptedServer, openai_backend, openai_body
from vlmgloc.perception.vlm.client import SUMMARY_PERIOD_S, VlmClient

REQUESTS = 6


def _ask_many(url: str, png_bytes: bytes) -> VlmClient:
    client = VlmClient(openai_backend(url))
    for i in range(REQUESTS):
        assert client.ask([png_bytes], f"prompt {i}").response is not None
    return client


def test_requests_log_no_info_line_each(openai_key, png_bytes, caplog):
    with ScriptedServer([Reply(200, openai_body(GROCERY_ANSWER))] * REQUESTS) as server:
        with caplog.at_level(logging.INFO):
            _ask_many(server.url, png_bytes)
    info = [r for r in caplog.records if r.levelno >= logging.INFO]
    assert info == [], [f"{r.name}: {r.getMessage()}" for r in info]


def test_with_debug_each_request_is_shown_and_the_summary_is_periodic(openai_key, png_bytes, caplog):
    with ScriptedServer([Reply(200, openai_body(GROCERY_ANSWER))] * REQUESTS) as server:
        with caplog.at_level(logging.DEBUG):
            client = _ask_many(server.url, png_bytes)
    http_lines = [r for r in caplog.records if r.name.startswith("httpx") and "HTTP Request" in r.getMessage()]
    assert len(http_lines) == REQUESTS and all(r.levelno == logging.DEBUG for r in http_lines)
    caplog.clear()
    with caplog.at_level(logging.INFO):
        client._log_summary(time.monotonic() + SUMMARY_PERIOD_S + 1.0)
        client._log_summary(time.monotonic() + SUMMARY_PERIOD_S + 2.0)  # within the period: nothing more
    summaries = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
    assert summaries == [f"openai: {REQUESTS} requests (0 cached, 0 failed), " + summaries[0].split("), ", 1)[1]]
