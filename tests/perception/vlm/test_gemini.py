"""The Gemini back end against a loopback server speaking the REST generateContent protocol."""

from __future__ import annotations

import base64
import logging

import pytest

from tests.perception.vlm.fake_servers import Reply, ScriptedServer, gemini_body, gemini_error
from vlmgloc.errors import VlmBackendError
from vlmgloc.perception.parsing import parse_vlm_text
from vlmgloc.perception.vlm.base import PermanentVlmError, TransientVlmError
from vlmgloc.perception.vlm.gemini import GeminiBackend
from vlmgloc.perception.vlm.prompts import load_prompt, response_schema
from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy

LAB_ANSWER = '[{"box": [100, 200, 400, 500], "label": "red fire extinguisher on wall", "perm": "S", "conf": 0.9}]'
PATH = "/v1beta/models/gemini-3-flash-preview:generateContent"


def test_success_sends_image_prompt_schema_and_reads_usage(gemini_key, png_bytes):
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER, prompt_tokens=1234, output_tokens=56))]) as server:
        backend = GeminiBackend(base_url=server.url, timeout_s=5, api_key_env="GEMINI_API_KEY")
        response = backend.generate([png_bytes], load_prompt("lab"), response_schema("lab"))
        request = server.requests[0]
    assert request.path == PATH
    assert request.headers["x-goog-api-key"] == gemini_key
    parts = request.body["contents"][0]["parts"]
    assert parts[0]["inlineData"]["mime_type"] == "image/png"
    assert base64.b64decode(parts[0]["inlineData"]["data"]) == png_bytes
    assert parts[1]["text"] == load_prompt("lab")
    config = request.body["generationConfig"]
    assert config["temperature"] == 0.3
    assert config["responseMimeType"] == "application/json"
    assert config["responseJsonSchema"] == response_schema("lab")
    assert response.text == LAB_ANSWER
    assert (response.input_tokens, response.output_tokens, response.finish_reason) == (1234, 56, "stop")
    assert response.model == "gemini-3-flash-preview"
    assert response.latency_s > 0
    assert parse_vlm_text(response.text, "lab").kept == 1


def test_fenced_and_malformed_answers_come_back_raw_for_the_parser(gemini_key, png_bytes):
    fenced = "Here you go:\n```json\n" + LAB_ANSWER.replace("]", ",]") + "\n```"
    with ScriptedServer([Reply(200, gemini_body(fenced))]) as server:
        response = GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)
    assert response.text == fenced
    parsed = parse_vlm_text(response.text, "lab")
    assert parsed.kept == 1 and parsed.repairs


def test_max_tokens_is_reported_as_truncated(gemini_key, png_bytes):
    cut = LAB_ANSWER[:-30]
    with ScriptedServer([Reply(200, gemini_body(cut, finish_reason="MAX_TOKENS"))]) as server:
        response = GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)
    assert response.truncated and response.text == cut


@pytest.mark.parametrize("reason", ["SAFETY", "RECITATION", "PROHIBITED_CONTENT"])
def test_safety_stops_fail_with_the_reason(gemini_key, png_bytes, reason):
    with ScriptedServer([Reply(200, gemini_body("", finish_reason=reason))]) as server:
        with pytest.raises(PermanentVlmError) as caught:
            GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)
    assert caught.value.reason == reason.lower() and caught.value.paid and not caught.value.fatal


def test_blocked_prompt_fails(gemini_key, png_bytes):
    body = {"promptFeedback": {"blockReason": "SAFETY"}, "usageMetadata": {"promptTokenCount": 10}}
    with ScriptedServer([Reply(200, body)]) as server:
        with pytest.raises(PermanentVlmError, match="blocked"):
            GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)


def test_429_then_success_waits_for_retry_after(gemini_key, png_bytes):
    script = [
        Reply(429, gemini_error(429, "RESOURCE_EXHAUSTED", "quota"), {"Retry-After": "7"}),
        Reply(503, gemini_error(503, "UNAVAILABLE", "overloaded")),
        Reply(200, gemini_body(LAB_ANSWER)),
    ]
    waits: list[float] = []
    with ScriptedServer(script) as server:
        backend = GeminiBackend(base_url=server.url, timeout_s=5)
        retrier = Retrier(RetryPolicy(max_attempts=4, initial_delay_s=0.5), rng=None, sleep=waits.append)
        response = retrier.call(lambda: backend.generate([png_bytes], "p", None))
        hits = server.hits
    assert response.text == LAB_ANSWER
    assert hits == 3, "the SDK must not retry on its own"
    assert waits == [7.0, 1.0]


def test_transient_errors_carry_status_and_retry_after(gemini_key, png_bytes):
    with ScriptedServer([Reply(429, gemini_error(429, "RESOURCE_EXHAUSTED", "quota"), {"Retry-After": "3"})]) as server:
        with pytest.raises(TransientVlmError) as caught:
            GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)
        assert server.hits == 1
    assert caught.value.status == 429 and caught.value.retry_after_s == 3.0


def test_timeout_is_transient(gemini_key, png_bytes):
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER), delay_s=2.0)]) as server:
        with pytest.raises(TransientVlmError, match="timed out"):
            GeminiBackend(base_url=server.url, timeout_s=0.3).generate([png_bytes], "p", None)


def test_server_gone_is_transient(gemini_key, png_bytes, dead_url):
    with pytest.raises(TransientVlmError, match="connection"):
        GeminiBackend(base_url=dead_url, timeout_s=2).generate([png_bytes], "p", None)


def test_dropped_connection_is_transient(gemini_key, png_bytes):
    with ScriptedServer([Reply(drop=True)]) as server:
        with pytest.raises(TransientVlmError):
            GeminiBackend(base_url=server.url, timeout_s=2).generate([png_bytes], "p", None)


def test_rejected_key_is_fatal_and_never_leaks(gemini_key, png_bytes, caplog):
    echo = gemini_error(400, "INVALID_ARGUMENT", f"API key not valid: {gemini_key}")
    caplog.set_level(logging.DEBUG)
    with ScriptedServer([Reply(403, echo)]) as server:
        with pytest.raises(PermanentVlmError) as caught:
            GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)
    assert caught.value.fatal and caught.value.reason == "auth"
    assert gemini_key not in str(caught.value) and "***" in str(caught.value)
    assert caught.value.__cause__ is None and caught.value.__context__ is None
    assert gemini_key not in caplog.text
    assert gemini_key not in repr(GeminiBackend(base_url=server.url))


def test_missing_key_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    with pytest.raises(VlmBackendError, match="GEMINI_API_KEY"):
        GeminiBackend()


def test_google_api_key_is_the_fallback(monkeypatch, png_bytes):
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_GEMINI_BASE_URL", raising=False)
    monkeypatch.setenv("GOOGLE_API_KEY", "google-key-xyz")
    assert GeminiBackend()._key == "google-key-xyz"  # the official endpoint (no request sent)
    with ScriptedServer([Reply(200, gemini_body("[]"))]) as server:
        GeminiBackend(base_url=server.url, timeout_s=5, api_key_env="GOOGLE_API_KEY").generate([png_bytes], "p", None)
        assert server.requests[0].headers["x-goog-api-key"] == "google-key-xyz"
