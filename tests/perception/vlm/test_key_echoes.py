"""A server that answers a wrong key with part of it (its first characters and a masked rest, as providers do) gets
none of it into an error line or a log; answers keep their text (four letters of a key can be part of a label)."""

from __future__ import annotations

import logging

import pytest

from tests.perception.vlm.fake_servers import (
    GEMINI_KEY,
    OPENAI_KEY,
    Reply,
    ScriptedServer,
    gemini_error,
    openai_backend,
    openai_error,
)
from vlmgloc.perception.vlm.base import PermanentVlmError, redact
from vlmgloc.perception.vlm.gemini import GeminiBackend


def masked(key: str, shown: int) -> str:
    return key[:shown] + "*" * 20 + key[-4:]


@pytest.mark.parametrize("shown", [4, 6, 10, len(OPENAI_KEY) - 1])
def test_an_openai_401_echoing_part_of_the_key_leaks_none_of_it(openai_key, png_bytes, caplog, shown):
    caplog.set_level(logging.DEBUG)
    echo = masked(openai_key, shown)
    reply = Reply(401, openai_error(f"Incorrect API key provided: {echo}.", code="invalid_api_key"))
    with ScriptedServer([reply]) as server:
        with pytest.raises(PermanentVlmError) as caught:
            openai_backend(server.url).generate([png_bytes], "p", None)
    line = str(caught.value)
    assert "Incorrect API key provided: ***" in line
    assert openai_key[:4] not in line and openai_key[-4:] not in line
    assert openai_key[:4] not in caplog.text


def test_a_gemini_400_echoing_the_key_prefix_leaks_none_of_it(gemini_key, png_bytes):
    reply = Reply(
        400,
        gemini_error(400, "INVALID_ARGUMENT", f"API key not valid: {GEMINI_KEY[:6]}... Please pass a valid API key."),
    )
    with ScriptedServer([reply]) as server:
        with pytest.raises(PermanentVlmError) as caught:
            GeminiBackend(base_url=server.url, timeout_s=5).generate([png_bytes], "p", None)
    assert GEMINI_KEY[:4] not in str(caught.value) and "API key not valid: ***" in str(caught.value)


def test_answers_are_only_cleaned_of_whole_keys():
    label = f"desk {OPENAI_KEY[:4]} label"
    assert redact(label, [OPENAI_KEY]) == label
    assert redact(f"echo {OPENAI_KEY}", [OPENAI_KEY]) == "echo ***"
    assert redact(f"echo {OPENAI_KEY[:6]}", [OPENAI_KEY], echoes=True) == "echo ***"
