"""Loopback HTTP servers that speak the Gemini REST and OpenAI chat-completions wire protocols.

Each server runs ``http.server`` in a thread on 127.0.0.1 and answers from a script: a list of
:class:`Reply` objects consumed in order (the last one repeats). Every request is recorded, so
tests can count hits and inspect what the SDK really sent.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vlmgloc.perception.vlm.openai_compat import OpenAICompatBackend

__all__ = [
    "GEMINI_KEY",
    "OPENAI_KEY",
    "Reply",
    "Recorded",
    "ScriptedServer",
    "gemini_body",
    "openai_body",
    "gemini_error",
    "openai_error",
    "openai_backend",
    "GROCERY_ANSWER",
]

# The keys the fixtures in tests/perception/conftest.py put in the environment: any leak of them is a failure.
GEMINI_KEY = "AIzaSy-LOOPBACK-gemini-secret-7Q9"
OPENAI_KEY = "sk-loopback-openai-secret-3F1"
# A grocery answer in the prompt's JSON shape, as an OpenAI-compatible server returns it.
GROCERY_ANSWER = (
    '{"products": [{"id": "C0", "product_name": "MDH Chana Masala", "brand": "MDH", '
    '"category": "Spices", "is_blurry": false}], "suitable_for_localization": true}'
)


@dataclass
class Reply:
    """One scripted answer: status, JSON body, extra headers, a delay before answering, or a dropped connection."""

    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    drop: bool = False


@dataclass
class Recorded:
    method: str
    path: str
    headers: dict[str, str]
    body: Any


class ScriptedServer:
    """A threaded loopback server answering POSTs from a script (or a function of the request)."""

    def __init__(self, script: list[Reply] | Callable[[Recorded, int], Reply]):
        self.script = script
        self.requests: list[Recorded] = []
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: Any) -> None:
                return

            def do_POST(self) -> None:  # noqa: N802 (http.server naming)
                length = int(self.headers.get("Content-Length", "0"))
                raw = self.rfile.read(length) if length else b""
                try:
                    body = json.loads(raw) if raw else None
                except json.JSONDecodeError:
                    body = raw.decode("utf-8", "replace")
                record = Recorded("POST", self.path, {k.lower(): v for k, v in self.headers.items()}, body)
                with outer._lock:
                    outer.requests.append(record)
                    index = len(outer.requests) - 1
                    outer._arrived.notify_all()
                reply = outer._reply(record, index)
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                if reply.drop:
                    self.close_connection = True
                    self.connection.shutdown(2)
                    return
                payload = json.dumps(reply.body).encode() if not isinstance(reply.body, bytes) else reply.body
                try:
                    self.send_response(reply.status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(payload)))
                    for key, value in reply.headers.items():
                        self.send_header(key, value)
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    return

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)

    def _reply(self, record: Recorded, index: int) -> Reply:
        if callable(self.script):
            return self.script(record, index)
        return self.script[min(index, len(self.script) - 1)]

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}"

    @property
    def hits(self) -> int:
        with self._lock:
            return len(self.requests)

    def wait_for_hits(self, count: int, timeout_s: float = 10.0) -> bool:
        """Block until ``count`` requests have arrived (a condition, not a guessed sleep); False on timeout."""
        with self._arrived:
            return self._arrived.wait_for(lambda: len(self.requests) >= count, timeout_s)

    def __enter__(self) -> ScriptedServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def gemini_body(
    text: str,
    finish_reason: str = "STOP",
    prompt_tokens: int = 1200,
    output_tokens: int = 150,
    model_version: str = "gemini-3-flash-preview",
) -> dict[str, Any]:
    """A generateContent response as the Gemini REST API returns it."""
    return {
        "candidates": [
            {
                "content": {"parts": [{"text": text}], "role": "model"},
                "finishReason": finish_reason,
                "index": 0,
            }
        ],
        "usageMetadata": {
            "promptTokenCount": prompt_tokens,
            "candidatesTokenCount": output_tokens,
            "totalTokenCount": prompt_tokens + output_tokens,
        },
        "modelVersion": model_version,
        "responseId": "loopback-1",
    }


def gemini_error(code: int, status: str, message: str) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "status": status}}


def openai_body(
    text: str,
    finish_reason: str = "stop",
    model: str = "qwen2.5-vl",
    prompt_tokens: int = 900,
    completion_tokens: int = 120,
) -> dict[str, Any]:
    """A /v1/chat/completions response as OpenAI (and vLLM, Ollama, llama.cpp) return it."""
    return {
        "id": "chatcmpl-loopback",
        "object": "chat.completion",
        "created": 1700000000,
        "model": model,
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": text},
                "finish_reason": finish_reason,
            }
        ],
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        },
    }


def openai_error(message: str, kind: str = "invalid_request_error", code: str | None = None) -> dict[str, Any]:
    return {"error": {"message": message, "type": kind, "param": None, "code": code}}


def openai_backend(url: str, **kw: Any) -> OpenAICompatBackend:
    """A back end for a loopback server; it gets the test key only by naming its variable (as a user must)."""
    from vlmgloc.perception.vlm.openai_compat import OpenAICompatBackend

    kw.setdefault("api_key_env", "OPENAI_API_KEY" if os.environ.get("OPENAI_API_KEY") else None)
    return OpenAICompatBackend(model="Qwen/Qwen2.5-VL-7B-Instruct", base_url=url + "/v1", timeout_s=5, **kw)
