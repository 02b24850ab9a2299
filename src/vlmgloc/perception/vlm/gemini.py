"""Gemini through the ``google-genai`` SDK (the paper's VLM: ``gemini-3-flash-preview``, temperature 0.3).

One ``generateContent`` request per call: the images as inline parts, then the prompt, JSON response
mode with the answer's JSON schema. The SDK's own retries are switched off (``attempts=1``) because
``retry.py`` retries every back end the same way; every request has a total deadline (``timeout_s``)
and a response size cap (``transport.py``).

Keys: ``GEMINI_API_KEY`` (else ``GOOGLE_API_KEY``) goes only to
``https://generativelanguage.googleapis.com``. Any other ``base_url`` (a proxy, a test server) gets
the key in the variable the user names (``api_key_env``), else the placeholder ``EMPTY``; the SDK's
``GOOGLE_GEMINI_BASE_URL`` fallback is resolved here so it cannot redirect a key. Keys are scrubbed
from every message this module raises or logs.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any

from vlmgloc.errors import MissingDependencyError, VlmBackendError
from vlmgloc.perception.vlm.base import (
    TRUNCATED,
    ImageInput,
    PermanentVlmError,
    TransientVlmError,
    VlmResponse,
    endpoint_key,
    image_bytes,
    image_mime_type,
    is_official_endpoint,
    known_secrets,
    parse_retry_after,
    redact,
    transport_exceptions,
)
from vlmgloc.perception.vlm.transport import (
    DEFAULT_MAX_RESPONSE_BYTES,
    bounded_http_client,
    budget_failure,
    request_budget,
)

__all__ = ["GeminiBackend", "DEFAULT_GEMINI_MODEL", "GEMINI_URL", "gemini_api_key"]

log = logging.getLogger(__name__)
DEFAULT_GEMINI_MODEL = "gemini-3-flash-preview"
GEMINI_URL = "https://generativelanguage.googleapis.com/"
_GEMINI_HOSTS = frozenset({"generativelanguage.googleapis.com"})
KEY_VARIABLES = ("GEMINI_API_KEY", "GOOGLE_API_KEY")
PLACEHOLDER_KEY = "EMPTY"
"""Sent to a custom endpoint when the user named no key variable (the SDK insists on some key)."""
_RETRYABLE_STATUS = frozenset({408, 429, 500, 502, 503, 504, 529})
_OK_FINISH = frozenset({"STOP", "FINISH_REASON_UNSPECIFIED", ""})


def gemini_api_key() -> str:
    """The API key from ``GEMINI_API_KEY`` (else ``GOOGLE_API_KEY``); a clear error if neither is set."""
    for name in KEY_VARIABLES:
        value = os.environ.get(name, "").strip()
        if value:
            return value
    raise VlmBackendError("the Gemini back end needs an API key: set GEMINI_API_KEY (or GOOGLE_API_KEY)")


def _enum_name(value: Any) -> str:
    if value is None:
        return ""
    return str(getattr(value, "value", value)).upper()


class GeminiBackend:
    """The Gemini API as a :class:`~vlmgloc.perception.vlm.base.VlmBackend`.

    Args:
        model: Gemini model name.
        temperature: sampling temperature (the paper: 0.3).
        timeout_s: per-request timeout.
        base_url: API endpoint override (tests point it at a loopback server).
        api_version: REST API version in the path (``/v1beta/models/{model}:generateContent``).
        max_output_tokens: output cap (None: the model's default).
        structured: send the answer's JSON schema (``response_json_schema``) when one is given.
        api_key_env: the environment variable holding the key for a custom ``base_url`` (None: send none).
        max_response_bytes: the largest response accepted.
    """

    name = "gemini"

    def __init__(
        self,
        model: str = DEFAULT_GEMINI_MODEL,
        temperature: float = 0.3,
        timeout_s: float = 120.0,
        base_url: str | None = None,
        api_version: str = "v1beta",
        max_output_tokens: int | None = None,
        structured: bool = True,
        api_key_env: str | None = None,
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
    ):
        try:
            from google import genai
            from google.genai import types
        except ImportError:
            raise MissingDependencyError.for_extra("google-genai", "vlm") from None
        if not timeout_s > 0:
            raise VlmBackendError(f"timeout must be positive, got {timeout_s} s")
        url = base_url or os.environ.get("GOOGLE_GEMINI_BASE_URL", "").strip() or GEMINI_URL
        official = is_official_endpoint(url, _GEMINI_HOSTS)
        key = endpoint_key(url, _GEMINI_HOSTS, KEY_VARIABLES, api_key_env)
        if key is None:
            if official:
                key = gemini_api_key()  # raises the clear "set GEMINI_API_KEY" error
            else:
                if any(os.environ.get(name, "").strip() for name in KEY_VARIABLES):
                    log.info(
                        "not sending GEMINI_API_KEY to %s (not generativelanguage.googleapis.com); name a "
                        "variable with --api-key-env to send a key to this server",
                        url,
                    )
                key = PLACEHOLDER_KEY
        self.model = model
        self.temperature = float(temperature)
        self.timeout_s = float(timeout_s)
        self.base_url = base_url
        self.url = url
        self.api_version = api_version
        self.max_output_tokens = max_output_tokens
        self.structured = structured
        self.max_response_bytes = int(max_response_bytes)
        self.cancelled = threading.Event()
        self._types = types
        self._key = key
        self._secrets = known_secrets([key if key != PLACEHOLDER_KEY else None])
        try:
            options = types.HttpOptions(
                base_url=url,
                api_version=api_version,
                timeout=int(round(self.timeout_s * 1000.0)),
                retry_options=types.HttpRetryOptions(attempts=1),
                httpx_client=bounded_http_client(url),
            )
            self._client = genai.Client(api_key=self._key, http_options=options)
        except Exception as error:  # the SDK raises ValueError and friends for bad options
            raise VlmBackendError(f"cannot create the Gemini client: {self._safe(str(error))}") from None

    def cancel(self) -> None:
        """Abandon in-flight requests (they end within ``transport.POLL_S``) and refuse new ones."""
        self.cancelled.set()

    def secrets(self) -> list[str]:
        """Key values to redact from anything stored (this back end's key and the provider variables')."""
        return list(self._secrets)

    def __repr__(self) -> str:
        return f"GeminiBackend(model={self.model!r}, base_url={self.base_url!r})"

    def _safe(self, text: str) -> str:
        return redact(text, [*self._secrets, self._key if self._key != PLACEHOLDER_KEY else None], echoes=True)

    def parameters(self) -> dict[str, Any]:
        return {
            "backend": self.name,
            "temperature": self.temperature,
            "max_output_tokens": self.max_output_tokens,
            "structured": self.structured,
        }

    def generate(self, images: list[ImageInput], prompt: str, schema: dict[str, Any] | None = None) -> VlmResponse:
        """One generateContent request; see the module docstring for the error policy."""
        types = self._types
        parts: list[Any] = []
        for image in images:
            data = image_bytes(image)
            parts.append(types.Part.from_bytes(data=data, mime_type=image_mime_type(data)))
        parts.append(prompt)
        config = types.GenerateContentConfig(
            temperature=self.temperature,
            max_output_tokens=self.max_output_tokens,
            response_mime_type="application/json" if schema is not None or self.structured else None,
            response_json_schema=schema if (schema is not None and self.structured) else None,
        )
        start = time.perf_counter()
        failure: Exception | None = None
        with request_budget(self.timeout_s, self.max_response_bytes, self.cancelled) as budget:
            try:
                response = self._client.models.generate_content(model=self.model, contents=parts, config=config)
            except Exception as error:  # translated below, outside the handler, so no SDK text rides along
                failure = budget_failure(budget, self.url, self.timeout_s) or self._translate(error)
        if failure is not None:
            raise failure
        latency = time.perf_counter() - start
        return self._response(response, latency)

    def _translate(self, error: Exception) -> VlmBackendError:
        """An SDK / transport exception as a transient or permanent error with a key-free message."""
        from google.genai import errors as genai_errors

        timeouts, transports = transport_exceptions()

        if isinstance(error, genai_errors.APIError):
            code = int(error.code or 0)
            headers = getattr(getattr(error, "response", None), "headers", None) or {}
            retry_after = parse_retry_after(headers.get("retry-after") if hasattr(headers, "get") else None)
            message = self._safe(f"Gemini API error {code} {error.status or ''}: {error.message or ''}".strip())
            if code in _RETRYABLE_STATUS:
                return TransientVlmError(message, status=code, retry_after_s=retry_after)
            reason = "auth" if code in (401, 403) else "bad_request" if code == 400 else f"http_{code}"
            return PermanentVlmError(message, status=code, reason=reason, fatal=code in (401, 403, 404))
        if isinstance(error, timeouts):
            return TransientVlmError(f"Gemini request timed out after {self.timeout_s:g} s")
        if isinstance(error, transports):
            return TransientVlmError(self._safe(f"Gemini connection failed: {type(error).__name__}: {error}"))
        return PermanentVlmError(
            self._safe(f"Gemini request failed: {type(error).__name__}: {error}"), reason="client_error"
        )

    def _response(self, response: Any, latency: float) -> VlmResponse:
        """Check block and finish reasons and pull out the answer text and usage."""
        feedback = getattr(response, "prompt_feedback", None)
        block = _enum_name(getattr(feedback, "block_reason", None))
        if block and block != "BLOCKED_REASON_UNSPECIFIED":
            raise PermanentVlmError(
                f"Gemini blocked the request ({block})", reason=f"blocked_{block.lower()}", paid=True
            )
        candidates = getattr(response, "candidates", None) or []
        if not candidates:
            raise PermanentVlmError("Gemini returned no candidates", reason="empty")
        candidate = candidates[0]
        content = getattr(candidate, "content", None)
        pieces = [
            p.text
            for p in (getattr(content, "parts", None) or [])
            if getattr(p, "text", None) and not getattr(p, "thought", False)
        ]
        text = "".join(pieces)
        finish = _enum_name(getattr(candidate, "finish_reason", None))
        if finish == "MAX_TOKENS":
            finish_reason = TRUNCATED
        elif finish in _OK_FINISH:
            finish_reason = "stop"
        else:
            raise PermanentVlmError(
                f"Gemini stopped the answer ({finish})", reason=finish.lower(), text=text, paid=True
            )
        usage = getattr(response, "usage_metadata", None)
        metadata: dict[str, Any] = {"finish": finish or None, "response_id": getattr(response, "response_id", None)}
        thoughts = getattr(usage, "thoughts_token_count", None)
        if thoughts is not None:
            metadata["thoughts_tokens"] = int(thoughts)
        return VlmResponse(
            text=text,
            model=getattr(response, "model_version", None) or self.model,
            latency_s=latency,
            input_tokens=getattr(usage, "prompt_token_count", None),
            output_tokens=getattr(usage, "candidates_token_count", None),
            finish_reason=finish_reason,
            raw_metadata=metadata,
        )
