"""OpenAI-compatible chat completions through the ``openai`` SDK: OpenAI itself and local servers.

vLLM, Ollama, llama.cpp's server, LM Studio and others speak ``POST {base_url}/chat/completions``.
Images go as base64 ``data:`` URLs in one user message; the answer's JSON schema goes as
``response_format={"type": "json_schema", ...}``. A server that rejects that (HTTP 400) is asked again
without it (the prompts already demand plain JSON), and the back end remembers, so later requests go
plain at once. The SDK's own retries are off (``max_retries=0``); ``retry.py`` retries every back end
alike. Every request has a total deadline (``timeout_s``) and a response size cap (``transport.py``).

Keys: ``OPENAI_API_KEY`` goes only to ``https://api.openai.com``. Any other ``base_url`` (a local
vLLM, a proxy) gets the key in the variable the user names (``api_key_env``), else the placeholder
``EMPTY``; the SDK's own environment fallbacks (``OPENAI_BASE_URL``, ``OPENAI_ADMIN_KEY``,
``OPENAI_ORG_ID``, ``OPENAI_PROJECT_ID``) are resolved here so they cannot redirect a key. Keys are
scrubbed from every message.
"""

from __future__ import annotations

import base64
import copy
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
)
from vlmgloc.perception.vlm.transport import (
    DEFAULT_MAX_RESPONSE_BYTES,
    bounded_http_client,
    budget_failure,
    request_budget,
)

__all__ = ["OpenAICompatBackend", "DEFAULT_OPENAI_MODEL", "LOCAL_SERVER_KEY", "OPENAI_URL", "strict_schema"]

DEFAULT_OPENAI_MODEL = "gpt-4o-mini"
OPENAI_URL = "https://api.openai.com/v1"
_OPENAI_HOSTS = frozenset({"api.openai.com"})
LOCAL_SERVER_KEY = "EMPTY"
"""Sent as the bearer token when a local server needs no key (the vLLM convention)."""
log = logging.getLogger(__name__)
_RETRYABLE_STATUS = frozenset({408, 409, 429, 500, 502, 503, 504, 529})
_UNSUPPORTED_STRICT_KEYWORDS = ("minItems", "maxItems", "minLength", "maxLength", "pattern", "format")


def strict_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """A schema OpenAI's strict structured outputs accept: an object at the root, no length keywords.

    A root array (the lab answer) is wrapped as ``{"objects": [...]}``, the form the dataset's lab
    annotations use, which the annotation parser reads as well as a bare array.
    """

    def strip(node: Any) -> Any:
        if isinstance(node, dict):
            return {k: strip(v) for k, v in node.items() if k not in _UNSUPPORTED_STRICT_KEYWORDS}
        if isinstance(node, list):
            return [strip(v) for v in node]
        return node

    cleaned: dict[str, Any] = strip(copy.deepcopy(schema))
    if cleaned.get("type") != "object":
        cleaned = {
            "type": "object",
            "properties": {"objects": cleaned},
            "required": ["objects"],
            "additionalProperties": False,
        }
    return cleaned


class OpenAICompatBackend:
    """An OpenAI-compatible chat-completions server as a :class:`~vlmgloc.perception.vlm.base.VlmBackend`.

    Args:
        model: model name as the server knows it (``gpt-4o-mini``, ``Qwen/Qwen2.5-VL-7B-Instruct``, ...).
        base_url: server root including ``/v1`` (None: api.openai.com).
        temperature: sampling temperature.
        timeout_s: per-request timeout.
        max_tokens: output cap (None: the server's default).
        structured: send ``response_format`` json_schema when a schema is given.
        image_detail: OpenAI's ``detail`` for images (``auto``, ``low``, ``high``).
        api_key_env: the environment variable holding the key for a custom ``base_url`` (None: send none).
        max_response_bytes: the largest response accepted.
    """

    name = "openai"

    def __init__(
        self,
        model: str = DEFAULT_OPENAI_MODEL,
        base_url: str | None = None,
        temperature: float = 0.3,
        timeout_s: float = 120.0,
        max_tokens: int | None = None,
        structured: bool = True,
        image_detail: str = "auto",
        api_key_env: str | None = None,
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
    ):
        try:
            import openai
        except ImportError:
            raise MissingDependencyError.for_extra("openai", "vlm") from None
        if not timeout_s > 0:
            raise VlmBackendError(f"timeout must be positive, got {timeout_s} s")
        url = (base_url or os.environ.get("OPENAI_BASE_URL", "").strip() or OPENAI_URL).rstrip("/")
        official = is_official_endpoint(url, _OPENAI_HOSTS)
        key = endpoint_key(url, _OPENAI_HOSTS, ("OPENAI_API_KEY",), api_key_env)
        if key is None:
            if official:
                raise VlmBackendError(
                    "the OpenAI back end needs OPENAI_API_KEY (or --base-url for a local server that needs no key)"
                )
            if os.environ.get("OPENAI_API_KEY", "").strip():
                log.info(
                    "not sending OPENAI_API_KEY to %s (not api.openai.com); name a variable with "
                    "--api-key-env to send a key to this server",
                    url,
                )
            key = LOCAL_SERVER_KEY
        self._key = key
        self._secrets = known_secrets([key if key != LOCAL_SERVER_KEY else None])
        self.model = model
        self.base_url = base_url
        self.url = url
        self.temperature = float(temperature)
        self.timeout_s = float(timeout_s)
        self.max_tokens = max_tokens
        self.structured = structured
        self.image_detail = image_detail
        self.max_response_bytes = int(max_response_bytes)
        self.cancelled = threading.Event()
        self._schema_supported: bool | None = None
        self._lock = threading.Lock()
        self._client = openai.OpenAI(
            base_url=url,
            api_key=key,
            timeout=self.timeout_s,
            max_retries=0,
            organization=os.environ.get("OPENAI_ORG_ID") if official else None,
            project=os.environ.get("OPENAI_PROJECT_ID") if official else None,
            http_client=bounded_http_client(url),
        )
        if not official:  # the SDK reads these from the environment when given None: never to a custom server
            self._client.admin_api_key = None
            self._client.organization = None
            self._client.project = None

    def cancel(self) -> None:
        """Abandon in-flight requests (they end within ``transport.POLL_S``) and refuse new ones."""
        self.cancelled.set()

    def secrets(self) -> list[str]:
        """Key values to redact from anything stored (this back end's key and the provider variables')."""
        return list(self._secrets)

    def __repr__(self) -> str:
        return f"OpenAICompatBackend(model={self.model!r}, base_url={self.base_url!r})"

    @property
    def schema_supported(self) -> bool | None:
        """Whether this server took ``response_format`` json_schema (None: not yet known)."""
        return self._schema_supported

    def _safe(self, text: str) -> str:
        return redact(text, list(self._secrets), echoes=True)

    def parameters(self) -> dict[str, Any]:
        return {
            "backend": self.name,
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
            "structured": self.structured,
        }

    def _messages(self, images: list[ImageInput], prompt: str) -> list[dict[str, Any]]:
        content: list[dict[str, Any]] = []
        for image in images:
            data = image_bytes(image)
            url = f"data:{image_mime_type(data)};base64,{base64.b64encode(data).decode('ascii')}"
            content.append({"type": "image_url", "image_url": {"url": url, "detail": self.image_detail}})
        content.append({"type": "text", "text": prompt})
        return [{"role": "user", "content": content}]

    def generate(self, images: list[ImageInput], prompt: str, schema: dict[str, Any] | None = None) -> VlmResponse:
        """One chat-completions request (two if the server rejects the schema the first time)."""
        messages = self._messages(images, prompt)
        use_schema = schema is not None and self.structured and self._schema_supported is not False
        if use_schema:
            response_format = {
                "type": "json_schema",
                "json_schema": {"name": "vlm_annotation", "schema": strict_schema(schema or {}), "strict": True},
            }
            try:
                result = self._request(messages, response_format)
            except PermanentVlmError as error:
                if error.status != 400:
                    raise
                result = self._request(messages, None)
                with self._lock:
                    self._schema_supported = False
                return result
            with self._lock:
                self._schema_supported = True
            return result
        return self._request(messages, None)

    def _request(self, messages: list[dict[str, Any]], response_format: dict[str, Any] | None) -> VlmResponse:
        kwargs: dict[str, Any] = {"model": self.model, "messages": messages, "temperature": self.temperature}
        if self.max_tokens is not None:
            kwargs["max_tokens"] = self.max_tokens
        if response_format is not None:
            kwargs["response_format"] = response_format
        start = time.perf_counter()
        failure: Exception | None = None
        with request_budget(self.timeout_s, self.max_response_bytes, self.cancelled) as budget:
            try:
                completion = self._client.chat.completions.create(**kwargs)
            except Exception as error:  # translated below, outside the handler, so no SDK text rides along
                failure = budget_failure(budget, self._where(), self.timeout_s) or self._translate(error)
        if failure is not None:
            raise failure
        latency = time.perf_counter() - start
        return self._response(completion, latency, response_format is not None)

    def _translate(self, error: Exception) -> VlmBackendError:
        import openai

        if isinstance(error, openai.APITimeoutError):
            return TransientVlmError(f"request to {self._where()} timed out after {self.timeout_s:g} s")
        if isinstance(error, openai.APIConnectionError):
            return TransientVlmError(self._safe(f"cannot reach {self._where()}: {error}"))
        if isinstance(error, openai.APIStatusError):
            status = int(error.status_code)
            body = error.body if isinstance(error.body, dict) else {}
            inner = body["error"] if isinstance(body.get("error"), dict) else body
            code = inner.get("code")
            detail = inner.get("message") or error.message
            message = self._safe(f"{self._where()} answered HTTP {status}: {detail}")
            if status in _RETRYABLE_STATUS and code != "insufficient_quota":
                retry_after = parse_retry_after(error.response.headers.get("retry-after"))
                return TransientVlmError(message, status=status, retry_after_s=retry_after)
            reason = "auth" if status in (401, 403) else "bad_request" if status == 400 else f"http_{status}"
            if code == "insufficient_quota":
                reason = "quota"
            return PermanentVlmError(
                message, status=status, reason=reason, fatal=status in (401, 403, 404) or reason == "quota"
            )
        return PermanentVlmError(
            self._safe(f"OpenAI-compatible request failed: {type(error).__name__}: {error}"), reason="client_error"
        )

    def _where(self) -> str:
        return self.base_url or self.url

    def _response(self, completion: Any, latency: float, structured: bool) -> VlmResponse:
        choices = getattr(completion, "choices", None) or []
        if not choices:
            raise PermanentVlmError(f"{self._where()} returned no choices", reason="empty")
        choice = choices[0]
        message = choice.message
        refusal = getattr(message, "refusal", None)
        if refusal:
            raise PermanentVlmError(self._safe(f"the model refused: {refusal}"), reason="refusal", paid=True)
        text = message.content or ""
        finish = (choice.finish_reason or "stop").lower()
        if finish == "length":
            finish_reason = TRUNCATED
        elif finish == "content_filter":
            raise PermanentVlmError(
                "the server's content filter stopped the answer", reason="content_filter", text=text, paid=True
            )
        else:
            finish_reason = "stop"
        usage = getattr(completion, "usage", None)
        return VlmResponse(
            text=text,
            model=getattr(completion, "model", None) or self.model,
            latency_s=latency,
            input_tokens=getattr(usage, "prompt_tokens", None),
            output_tokens=getattr(usage, "completion_tokens", None),
            finish_reason=finish_reason,
            raw_metadata={"finish": finish, "response_id": getattr(completion, "id", None), "structured": structured},
        )
