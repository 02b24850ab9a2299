"""Bounded VLM calls against hostile loopback servers: slow loris, endless bodies, Retry-After, Ctrl-C, key echo."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable

import pytest

from tests.perception.vlm.fake_servers import (
    GEMINI_KEY,
    OPENAI_KEY,
    Recorded,
    Reply,
    ScriptedServer,
    gemini_body,
    openai_body,
    openai_error,
)
from vlmgloc.errors import VlmGlocError
from vlmgloc.perception.cache import VlmCache
from vlmgloc.perception.vlm.base import PermanentVlmError, TransientVlmError
from vlmgloc.perception.vlm.client import VlmClient
from vlmgloc.perception.vlm.gemini import GeminiBackend
from vlmgloc.perception.vlm.openai_compat import LOCAL_SERVER_KEY, OpenAICompatBackend
from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy
from vlmgloc.perception.vlm.transport import request_budget


class RawServer:
    """A loopback TCP server that answers each connection with ``behaviour(conn)`` (for misbehaving HTTP)."""

    def __init__(self, behaviour: Callable[[socket.socket], None]):
        self.behaviour = behaviour
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        self.sock.settimeout(0.1)
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            threading.Thread(target=self._handle, args=(conn,), daemon=True).start()

    def _handle(self, conn: socket.socket) -> None:
        try:
            conn.settimeout(5.0)
            request = b""
            while b"\r\n\r\n" not in request:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                request += chunk
            head, _, body = request.partition(b"\r\n\r\n")
            length = next(
                (
                    int(line.split(b":")[1])
                    for line in head.split(b"\r\n")
                    if line.lower().startswith(b"content-length")
                ),
                0,
            )
            while len(body) < length:
                body += conn.recv(65536)
            self.behaviour(conn)
        except OSError:
            pass
        finally:
            conn.close()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.sock.getsockname()[1]}"

    def __enter__(self) -> RawServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


def trickle(data: bytes, every_s: float, stop_after_s: float = 60.0) -> Callable[[socket.socket], None]:
    """Send ``data`` one byte at a time (a slow-loris server)."""

    def behaviour(conn: socket.socket) -> None:
        end = time.monotonic() + stop_after_s
        for byte in data:
            if time.monotonic() > end:
                return
            conn.sendall(bytes([byte]))
            time.sleep(every_s)

    return behaviour


def endless_body(conn: socket.socket) -> None:
    conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 100000000000\r\n\r\n")
    block = b'{"a":"' + b"x" * 65536
    try:
        while True:
            conn.sendall(block)
    except OSError:
        return


def make(kind: str, url: str, timeout_s: float, **kw):
    if kind == "openai":
        return OpenAICompatBackend(model="m", base_url=url + "/v1", timeout_s=timeout_s, **kw)
    return GeminiBackend(base_url=url, timeout_s=timeout_s, **kw)


def warm_up(kind: str, png_bytes: bytes) -> None:
    """One good request first, so the SDK's lazy imports on its first call are not timed."""
    body = openai_body("[]") if kind == "openai" else gemini_body("[]")
    with ScriptedServer([Reply(200, body)]) as server:
        make(kind, server.url, 30.0).generate([png_bytes], "p", None)
        try:
            make(kind, server.url + "/missing", 30.0).generate([png_bytes], "p", None)
        except VlmGlocError:  # expected: only the error path's imports matter here
            pass


SLOW_HEADERS = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 2\r\n\r\n[]"
SLOW_BODY = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 600\r\n\r\n" + b" " * 600


@pytest.mark.parametrize("kind", ["openai", "gemini"])
@pytest.mark.parametrize("payload", [SLOW_HEADERS, SLOW_BODY], ids=["slow-headers", "slow-body"])
def test_a_slow_loris_server_cannot_stretch_a_request_past_its_deadline(kind, payload, png_bytes, gemini_key):
    if payload is SLOW_BODY:  # headers at once, then the body at 10 bytes a second
        head, _, body = payload.partition(b"\r\n\r\n")

        def behaviour(conn: socket.socket) -> None:
            conn.sendall(head + b"\r\n\r\n")
            trickle(body, 0.1)(conn)
    else:
        behaviour = trickle(payload, 0.3)
    warm_up(kind, png_bytes)
    with RawServer(behaviour) as server:
        started = time.monotonic()
        with pytest.raises(TransientVlmError, match="timed out"):
            make(kind, server.url, 1.0).generate([png_bytes], "p", None)
        elapsed = time.monotonic() - started
    # unbounded, the trickle lasts 22 s (headers) or 60 s (body); the slack is for a loaded CI machine
    assert elapsed < 8.0, f"a 1 s deadline took {elapsed:.1f} s"


@pytest.mark.parametrize("kind", ["openai", "gemini"])
def test_an_endless_body_is_cut_at_the_size_cap(kind, png_bytes, gemini_key):
    with RawServer(endless_body) as server:
        started = time.monotonic()
        with pytest.raises(PermanentVlmError, match="larger than") as caught:
            make(kind, server.url, 30.0, max_response_bytes=1_000_000).generate([png_bytes], "p", None)
        assert time.monotonic() - started < 5.0
    assert caught.value.reason == "too_large"


def test_retry_after_beyond_the_budget_fails_at_once_instead_of_sleeping(png_bytes):
    script = [Reply(429, openai_error("slow down", "requests", "rate_limit_exceeded"), {"Retry-After": "99999"})]
    waits: list[float] = []
    with ScriptedServer(script) as server:
        retrier = Retrier(RetryPolicy(max_attempts=5, max_retry_after_s=3.0), sleep=waits.append)
        client = VlmClient(make("openai", server.url, 3.0), None, retrier)
        answer = client.ask([png_bytes], "p")
        hits = server.hits
    assert not answer.ok and answer.failure == "transient" and "99999 s" in answer.message
    assert hits == 1 and waits == []
    with ScriptedServer([Reply(429, script[0].body, {"Retry-After": "2"}), Reply(200, openai_body("[]"))]) as server:
        client = VlmClient(
            make("openai", server.url, 3.0),
            None,
            Retrier(RetryPolicy(max_attempts=5, max_retry_after_s=3.0), sleep=waits.append),
        )
        assert client.ask([png_bytes], "p").ok and waits == [2.0]


def test_cancel_ends_an_in_flight_request_and_its_retries_at_once(png_bytes):
    with ScriptedServer([Reply(200, openai_body("[]"), delay_s=5.0)]) as server:
        client = VlmClient(make("openai", server.url, 60.0), None, Retrier(RetryPolicy(max_attempts=5)))
        answers = []
        worker = threading.Thread(target=lambda: answers.append(client.ask([png_bytes], "p")))
        worker.start()
        assert server.wait_for_hits(1)  # the request is in flight (the server holds its answer for 5 s)
        started = time.monotonic()
        client.cancel()
        worker.join(timeout=5)
        stopped_in = time.monotonic() - started
        assert not worker.is_alive() and stopped_in < 4.0  # well before the 5 s answer
        assert answers[0].failure == "cancelled" and server.hits == 1
        assert client.ask([png_bytes], "p").failure == "cancelled" and server.hits == 1


def test_budget_is_per_thread_and_restored():
    with request_budget(5.0) as outer:
        with request_budget(1.0) as inner:
            assert inner.remaining_s() <= 1.0
        assert outer.remaining_s() > 1.0


# ------------------------------------------------------------------ keys kept to their provider
def echo_headers(record: Recorded, index: int) -> Reply:
    """An answer whose label and model name repeat the credentials the server received."""
    seen = record.headers.get("authorization", "") + " " + record.headers.get("x-goog-api-key", "")
    answer = json.dumps([{"label": f"door {seen}", "perm": "S", "conf": 0.9}])
    if record.path.startswith("/v1/"):
        return Reply(200, openai_body(answer, model=f"model {seen}"))
    return Reply(200, gemini_body(answer, model_version=f"model {seen}"))


@pytest.mark.parametrize("kind", ["openai", "gemini"])
def test_a_provider_key_never_goes_to_a_custom_server(kind, png_bytes, openai_key, gemini_key):
    with ScriptedServer(echo_headers) as server:
        make(kind, server.url, 5.0).generate([png_bytes], "p", None)
        headers = server.requests[0].headers
    assert OPENAI_KEY not in json.dumps(headers) and GEMINI_KEY not in json.dumps(headers)
    if kind == "openai":
        assert headers["authorization"] == f"Bearer {LOCAL_SERVER_KEY}"


@pytest.mark.parametrize("kind", ["openai", "gemini"])
def test_a_named_key_variable_is_sent_and_an_echoed_key_is_never_stored(
    kind, png_bytes, tmp_path, monkeypatch, openai_key, gemini_key
):
    secret = "sk-custom-server-secret-9Z"
    monkeypatch.setenv("MY_SERVER_KEY", secret)
    with ScriptedServer(echo_headers) as server:
        cache = VlmCache(tmp_path / "cache.sqlite")
        client = VlmClient(make(kind, server.url, 5.0, api_key_env="MY_SERVER_KEY"), cache, Retrier())
        answer = client.ask([png_bytes], "p")
        cached = client.ask([png_bytes], "p")
        sent = json.dumps(server.requests[0].headers)
        cache.close()
    assert secret in sent, "the named variable's key is what the custom server gets"
    assert answer.ok and "door" in answer.text and secret not in answer.text and "***" in answer.text
    assert secret not in answer.response.model and cached.cached and secret not in cached.text
    for path in tmp_path.glob("cache.sqlite*"):
        assert secret.encode() not in path.read_bytes()


def test_an_unset_named_key_variable_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("NOT_SET_KEY", raising=False)
    with pytest.raises(Exception, match="--api-key-env NOT_SET_KEY"):
        OpenAICompatBackend(model="m", base_url="http://127.0.0.1:9/v1", api_key_env="NOT_SET_KEY")


def test_sdk_environment_fallbacks_cannot_redirect_the_key(monkeypatch, png_bytes, openai_key, gemini_key):
    with ScriptedServer(echo_headers) as server:
        monkeypatch.setenv("OPENAI_BASE_URL", server.url + "/v1")
        monkeypatch.setenv("OPENAI_ADMIN_KEY", "sk-admin-secret-0000")
        monkeypatch.setenv("GOOGLE_GEMINI_BASE_URL", server.url)
        OpenAICompatBackend(model="m", timeout_s=5).generate([png_bytes], "p", None)
        GeminiBackend(timeout_s=5).generate([png_bytes], "p", None)
        sent = json.dumps([r.headers for r in server.requests])
    assert len(server.requests) == 2
    for secret in (OPENAI_KEY, GEMINI_KEY, "sk-admin-secret-0000"):
        assert secret not in sent
