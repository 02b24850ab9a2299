"""The OpenAI-compatible back end against a loopback /v1/chat/completions server."""

from __future__ import annotations

import base64
import logging

import pytest

from tests.perception.vlm.fake_servers import (
    GROCERY_ANSWER,
    Reply,
    ScriptedServer,
    openai_backend,
    openai_body,
    openai_error,
)
from vlmgloc.errors import VlmBackendError
from vlmgloc.perception.parsing import parse_vlm_text
from vlmgloc.perception.vlm.base import PermanentVlmError, TransientVlmError
from vlmgloc.perception.vlm.openai_compat import LOCAL_SERVER_KEY, OpenAICompatBackend, strict_schema
from vlmgloc.perception.vlm.prompts import response_schema
from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy


def test_success_sends_data_url_and_json_schema(openai_key, png_bytes):
    with ScriptedServer([Reply(200, openai_body(GROCERY_ANSWER))]) as server:
        b = openai_backend(server.url)
        response = b.generate([png_bytes], "describe", response_schema("grocery"))
        request = server.requests[0]
    assert request.path == "/v1/chat/completions"
    assert request.headers["authorization"] == f"Bearer {openai_key}"
    body = request.body
    assert body["model"] == "Qwen/Qwen2.5-VL-7B-Instruct" and body["temperature"] == 0.3
    image, text = body["messages"][0]["content"]
    assert image["type"] == "image_url"
    prefix = "data:image/png;base64,"
    assert image["image_url"]["url"].startswith(prefix)
    assert base64.b64decode(image["image_url"]["url"][len(prefix) :]) == png_bytes
    assert text == {"type": "text", "text": "describe"}
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["schema"] == strict_schema(response_schema("grocery"))
    assert b.schema_supported is True
    assert response.text == GROCERY_ANSWER and response.finish_reason == "stop"
    assert (response.input_tokens, response.output_tokens) == (900, 120)
    assert parse_vlm_text(response.text, "grocery").kept == 1


def test_lab_array_schema_is_wrapped_in_an_object_the_parser_reads():
    schema = strict_schema(response_schema("lab"))
    assert schema["type"] == "object" and schema["properties"]["objects"]["type"] == "array"
    assert "minItems" not in str(schema)
    parsed = parse_vlm_text('{"objects": [{"box": [1, 2, 3, 4], "label": "door", "perm": "S", "conf": 0.8}]}', "lab")
    assert parsed.kept == 1


def test_schema_rejected_falls_back_to_plain_json_and_remembers(openai_key, png_bytes):
    script = [
        Reply(400, openai_error("response_format 'json_schema' is not supported")),
        Reply(200, openai_body("[]")),
        Reply(200, openai_body("[]")),
    ]
    with ScriptedServer(script) as server:
        b = openai_backend(server.url)
        b.generate([png_bytes], "p", response_schema("lab"))
        b.generate([png_bytes], "p", response_schema("lab"))
        bodies = [r.body for r in server.requests]
    assert "response_format" in bodies[0]
    assert "response_format" not in bodies[1] and "response_format" not in bodies[2]
    assert b.schema_supported is False and len(bodies) == 3


def test_other_bad_request_still_fails(openai_key, png_bytes):
    with ScriptedServer([Reply(400, openai_error("image too large"))]) as server:
        b = openai_backend(server.url)
        with pytest.raises(PermanentVlmError, match="image too large"):
            b.generate([png_bytes], "p", response_schema("lab"))
        assert server.hits == 2
    assert b.schema_supported is None


def test_fenced_and_truncated_answers(openai_key, png_bytes):
    fenced = "```json\n" + GROCERY_ANSWER + "\n```"
    cut = GROCERY_ANSWER[:-40]
    with ScriptedServer(
        [Reply(200, openai_body(fenced)), Reply(200, openai_body(cut, finish_reason="length"))]
    ) as server:
        b = openai_backend(server.url, structured=False)
        first = b.generate([png_bytes], "p", None)
        second = b.generate([png_bytes], "p", None)
    assert parse_vlm_text(first.text, "grocery").kept == 1
    assert second.truncated and parse_vlm_text(second.text, "grocery").truncated


def test_content_filter_and_refusal_fail(openai_key, png_bytes):
    refusal = openai_body(None)
    refusal["choices"][0]["message"]["refusal"] = "I can't help with that."
    with ScriptedServer([Reply(200, openai_body("", finish_reason="content_filter")), Reply(200, refusal)]) as server:
        b = openai_backend(server.url)
        with pytest.raises(PermanentVlmError) as first:
            b.generate([png_bytes], "p", None)
        with pytest.raises(PermanentVlmError) as second:
            b.generate([png_bytes], "p", None)
    assert first.value.reason == "content_filter" and first.value.paid
    assert second.value.reason == "refusal"


def test_429_then_success_with_retry_after(openai_key, png_bytes):
    script = [
        Reply(429, openai_error("Rate limit reached", "requests", "rate_limit_exceeded"), {"Retry-After": "4"}),
        Reply(500, openai_error("server error", "server_error")),
        Reply(200, openai_body("[]")),
    ]
    waits: list[float] = []
    with ScriptedServer(script) as server:
        b = openai_backend(server.url)
        retrier = Retrier(RetryPolicy(max_attempts=5, initial_delay_s=0.25), sleep=waits.append)
        response = retrier.call(lambda: b.generate([png_bytes], "p", None))
        hits = server.hits
    assert response.text == "[]" and hits == 3
    assert waits == [4.0, 0.5]


def test_insufficient_quota_is_fatal_not_retried(openai_key, png_bytes):
    with ScriptedServer(
        [Reply(429, openai_error("You exceeded your quota", "insufficient_quota", "insufficient_quota"))]
    ) as server:
        with pytest.raises(PermanentVlmError) as caught:
            openai_backend(server.url).generate([png_bytes], "p", None)
    assert caught.value.fatal and caught.value.reason == "quota"


def test_timeout_and_server_gone_are_transient(openai_key, png_bytes, dead_url):
    with ScriptedServer([Reply(200, openai_body("[]"), delay_s=2.0)]) as server:
        slow = OpenAICompatBackend(model="m", base_url=server.url + "/v1", timeout_s=0.3)
        with pytest.raises(TransientVlmError, match="timed out"):
            slow.generate([png_bytes], "p", None)
    with pytest.raises(TransientVlmError, match="cannot reach"):
        OpenAICompatBackend(model="m", base_url=dead_url + "/v1", timeout_s=2).generate([png_bytes], "p", None)


def test_local_server_needs_no_key(monkeypatch, png_bytes):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with ScriptedServer([Reply(200, openai_body("[]"))]) as server:
        openai_backend(server.url).generate([png_bytes], "p", None)
        assert server.requests[0].headers["authorization"] == f"Bearer {LOCAL_SERVER_KEY}"
    with pytest.raises(VlmBackendError, match="OPENAI_API_KEY"):
        OpenAICompatBackend(model="gpt-4o-mini")


def test_key_never_leaks_from_errors_or_logs(openai_key, png_bytes, caplog):
    caplog.set_level(logging.DEBUG)
    with ScriptedServer(
        [Reply(401, openai_error(f"Incorrect API key provided: {openai_key}", code="invalid_api_key"))]
    ) as server:
        with pytest.raises(PermanentVlmError) as caught:
            openai_backend(server.url).generate([png_bytes], "p", None)
    assert caught.value.fatal and caught.value.reason == "auth"
    assert openai_key not in str(caught.value)
    assert caught.value.__context__ is None and caught.value.__cause__ is None
    assert openai_key not in caplog.text
