"""One cached, rate-limited, retried VLM request: what the annotate pipeline and online use call.

``VlmClient.ask`` looks the request up in the answer cache; on a miss it waits for the
requests-per-minute bucket, calls the back end under the retry policy and stores the answer. It
never raises for one request going wrong (the frame is marked failed instead), except when the
back end says no request can work (a rejected key, an unknown model): then it raises, because
every other frame would fail the same way. Every known API key value is redacted from an answer
before it is cached or returned (a server that echoes the key never gets it written to disk).
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, TypedDict

from vlmgloc.perception.cache import VlmCache, cache_key
from vlmgloc.perception.vlm.base import (
    ImageInput,
    PermanentVlmError,
    TransientVlmError,
    VlmBackend,
    VlmResponse,
    image_bytes,
    images_digest,
    known_secrets,
    redact,
    redact_response,
)
from vlmgloc.perception.vlm.prompts import prompt_digest
from vlmgloc.perception.vlm.retry import Retrier, TokenBucket

__all__ = ["Answer", "CallStats", "VlmClient", "SUMMARY_PERIOD_S"]

log = logging.getLogger(__name__)

SUMMARY_PERIOD_S = 60.0
"""Requests are logged one by one at DEBUG only; at INFO, one summary line per this many seconds."""


class _CacheMeta(TypedDict):
    """What the answer cache stores beside each answer (the keyword arguments of ``VlmCache.put_*``)."""

    backend: str
    images_digest: str
    prompt_digest: str
    parameters: dict[str, Any]
    model: str


@dataclass(frozen=True)
class Answer:
    """The outcome of one request.

    Attributes:
        response: the model's answer, or None when the request failed.
        cached: the answer (or refusal) came from the cache; no request was sent.
        failure: why there is no response (``"transient"`` after retries, a refusal reason, ...).
        message: a readable, key-free description of the failure.
        text: the raw text (the response's, or any partial text of a refusal).
    """

    response: VlmResponse | None
    cached: bool = False
    failure: str | None = None
    message: str | None = None
    text: str = ""

    @property
    def ok(self) -> bool:
        return self.response is not None


@dataclass
class CallStats:
    """Running totals shown in the progress bar and the final summary (thread-safe updates)."""

    requests: int = 0
    cache_hits: int = 0
    failures: int = 0
    latency_s: float = 0.0
    input_tokens: int = 0
    output_tokens: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add_response(self, response: VlmResponse) -> None:
        with self._lock:
            self.requests += 1
            self.latency_s += response.latency_s
            self.input_tokens += int(response.input_tokens or 0)
            self.output_tokens += int(response.output_tokens or 0)

    def add(self, **counts: int) -> None:
        with self._lock:
            for name, value in counts.items():
                setattr(self, name, getattr(self, name) + value)

    @property
    def mean_latency_s(self) -> float:
        return self.latency_s / self.requests if self.requests else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "requests": self.requests,
            "cache_hits": self.cache_hits,
            "failures": self.failures,
            "mean_latency_s": self.mean_latency_s,
            "input_tokens": self.input_tokens,
            "output_tokens": self.output_tokens,
        }


def _schema_digest(schema: dict[str, Any] | None) -> str | None:
    if schema is None:
        return None
    return hashlib.sha256(json.dumps(schema, sort_keys=True).encode("utf-8")).hexdigest()[:16]


class VlmClient:
    """A back end with the answer cache, a rate limit and retries around it.

    Args:
        backend: the VLM back end.
        cache: the answer cache (None: every request is sent).
        retrier: retry policy runner (None: a default :class:`Retrier` without jitter).
        rate_limiter: a shared requests-per-minute bucket (None: no limit).
    """

    def __init__(
        self,
        backend: VlmBackend,
        cache: VlmCache | None = None,
        retrier: Retrier | None = None,
        rate_limiter: TokenBucket | None = None,
    ):
        self.backend = backend
        self.cache = cache
        self.retrier = retrier or Retrier()
        self.rate_limiter = rate_limiter
        self.stats = CallStats()
        self.cancelled = threading.Event()
        self._summary_at = time.monotonic()
        self._summary_lock = threading.Lock()

    def cancel(self) -> None:
        """Stop: no new request, no further retry, and in-flight requests end as soon as they can (Ctrl-C)."""
        self.cancelled.set()
        self.retrier.cancel()
        stop = getattr(self.backend, "cancel", None)
        if callable(stop):
            stop()

    def request_key(
        self, images: list[bytes], prompt: str, schema: dict[str, Any] | None
    ) -> tuple[str, dict[str, Any]]:
        """Cache key and the parameters it covers for one request."""
        parameters = dict(self.backend.parameters())
        parameters["schema"] = _schema_digest(schema)
        return cache_key(images_digest(images), prompt_digest(prompt), self.backend.model, parameters), parameters

    def _send(self, images: list[bytes], prompt: str, schema: dict[str, Any] | None) -> VlmResponse:
        if self.rate_limiter is not None:
            self.rate_limiter.acquire()
        request: list[ImageInput] = list(images)
        return self.backend.generate(request, prompt, schema)

    def _secrets(self) -> list[str]:
        own = getattr(self.backend, "secrets", None)
        return known_secrets(own() if callable(own) else None)

    def ask(self, images: list[ImageInput], prompt: str, schema: dict[str, Any] | None = None) -> Answer:
        """The answer to one request: from the cache, else from the back end (then cached)."""
        answer = self._ask(images, prompt, schema)
        log.debug("%s request: %s", self.backend.name, "cached" if answer.cached else answer.failure or "answered")
        self._log_summary()
        return answer

    def _log_summary(self, now: float | None = None) -> None:
        """One INFO line with the running totals, at most every ``SUMMARY_PERIOD_S``."""
        now = time.monotonic() if now is None else now
        with self._summary_lock:
            if now - self._summary_at < SUMMARY_PERIOD_S:
                return
            self._summary_at = now
        s = self.stats
        log.info(
            "%s: %d requests (%d cached, %d failed), mean latency %.2f s, %d input / %d output tokens so far",
            self.backend.name,
            s.requests + s.cache_hits,
            s.cache_hits,
            s.failures,
            s.mean_latency_s,
            s.input_tokens,
            s.output_tokens,
        )

    def _ask(self, images: list[ImageInput], prompt: str, schema: dict[str, Any] | None) -> Answer:
        if self.cancelled.is_set():
            return Answer(None, failure="cancelled", message="the run was cancelled")
        encoded = [image_bytes(image) for image in images]
        key, parameters = self.request_key(encoded, prompt, schema)
        meta: _CacheMeta = {
            "backend": self.backend.name,
            "images_digest": images_digest(encoded),
            "prompt_digest": prompt_digest(prompt),
            "parameters": parameters,
            "model": self.backend.model,
        }
        if self.cache is not None:
            entry = self.cache.get(key)
            if entry is not None:
                self.stats.add(cache_hits=1)
                if entry.response is not None:
                    return Answer(entry.response, cached=True, text=entry.response.text)
                self.stats.add(failures=1)
                return Answer(None, cached=True, failure=entry.reason, message=entry.message, text=entry.text)
        try:
            response = self.retrier.call(
                lambda: self._send(encoded, prompt, schema), what=f"{self.backend.name} request"
            )
        except TransientVlmError as error:
            self.stats.add(failures=1)
            return Answer(None, failure="transient", message=error.message)
        except PermanentVlmError as error:
            self.stats.add(failures=1)
            if error.fatal:
                raise
            secrets = self._secrets()
            message, text = redact(error.message, list(secrets), echoes=True), redact(error.text, list(secrets))
            if error.paid and self.cache is not None:
                self.cache.put_refusal(key, error.reason, message, text, **meta)
            return Answer(None, failure=error.reason, message=message, text=text)
        response = redact_response(response, self._secrets())
        self.stats.add_response(response)
        if self.cache is not None:
            self.cache.put_response(key, response, **meta)
        return Answer(response, text=response.text)
