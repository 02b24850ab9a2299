"""What every VLM back end shares: the protocol, the response record, the error kinds, image encoding.

A back end turns images + a prompt (+ an optional JSON schema) into raw text and metadata. It does
not parse the text (``perception.parsing.parse_vlm_text`` does) and does not retry (``retry.py``
does, uniformly for every back end). Errors are sorted into two kinds so the retry loop can decide:
:class:`TransientVlmError` (429, 5xx, timeouts, dropped connections: try again later) and
:class:`PermanentVlmError` (bad request, bad key, refused content: trying again cannot help).
"""

from __future__ import annotations

import datetime
import hashlib
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from email.utils import parsedate_to_datetime
from typing import TYPE_CHECKING, Any, Protocol, Union, runtime_checkable

from vlmgloc.errors import VlmBackendError

if TYPE_CHECKING:
    from PIL import Image

__all__ = [
    "ImageInput",
    "VlmResponse",
    "VlmBackend",
    "TransientVlmError",
    "PermanentVlmError",
    "image_bytes",
    "image_mime_type",
    "images_digest",
    "redact",
    "redact_response",
    "known_secrets",
    "KEY_VARIABLES",
    "is_official_endpoint",
    "endpoint_key",
    "parse_retry_after",
    "transport_exceptions",
]

ImageInput = Union[bytes, "Image.Image"]

TRUNCATED = "truncated"
"""``VlmResponse.finish_reason`` when the model hit its output-token limit (the text may be cut)."""


@dataclass(frozen=True)
class VlmResponse:
    """One VLM answer.

    Attributes:
        text: the raw text the model returned (may be fenced, malformed or truncated).
        model: the model that answered (the server's model version where it reports one).
        latency_s: wall-clock seconds of the successful request.
        input_tokens / output_tokens: usage the server reported (None where it reports none).
        finish_reason: ``"stop"`` for a natural end, ``"truncated"`` for an output-token limit,
            else the server's own reason in lower case.
        raw_metadata: small JSON-safe extras (response id, server finish reason, ...); never secrets.
    """

    text: str
    model: str
    latency_s: float
    input_tokens: int | None = None
    output_tokens: int | None = None
    finish_reason: str = "stop"
    raw_metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def truncated(self) -> bool:
        return self.finish_reason == TRUNCATED

    def to_dict(self) -> dict[str, Any]:
        return {
            "text": self.text,
            "model": self.model,
            "latency_s": self.latency_s,
            "input_tokens": self.input_tokens,
            "output_tokens": self.output_tokens,
            "finish_reason": self.finish_reason,
            "raw_metadata": self.raw_metadata,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VlmResponse:
        return cls(
            text=str(data["text"]),
            model=str(data["model"]),
            latency_s=float(data.get("latency_s", 0.0)),
            input_tokens=data.get("input_tokens"),
            output_tokens=data.get("output_tokens"),
            finish_reason=str(data.get("finish_reason", "stop")),
            raw_metadata=dict(data.get("raw_metadata") or {}),
        )


@runtime_checkable
class VlmBackend(Protocol):
    """Images + prompt (+ JSON schema) -> raw text and metadata, one request (no retries)."""

    name: str
    model: str

    def generate(self, images: list[ImageInput], prompt: str, schema: dict[str, Any] | None = None) -> VlmResponse:
        """Send one request; raise :class:`TransientVlmError` or :class:`PermanentVlmError` on failure."""
        ...

    def parameters(self) -> dict[str, Any]:
        """Everything besides images, prompt and model that changes the answer (part of the cache key)."""
        ...


class TransientVlmError(VlmBackendError):
    """A failure worth retrying: rate limit, server error, timeout, dropped connection.

    Attributes:
        status: the HTTP status, or None for timeouts and connection errors.
        retry_after_s: the server's ``Retry-After``, in seconds, where it sent one.
    """

    def __init__(self, message: str, status: int | None = None, retry_after_s: float | None = None):
        super().__init__(message)
        self.status = status
        self.retry_after_s = retry_after_s


class PermanentVlmError(VlmBackendError):
    """A failure retrying cannot fix: bad request, rejected key, content refused by a safety filter.

    Attributes:
        status: the HTTP status where there is one.
        reason: a short machine-readable reason (``"safety"``, ``"bad_request"``, ``"auth"``, ...).
        text: whatever text the model produced before it was stopped ("" if none).
        paid: the model processed the request and declined (a safety stop, a refusal): the answer
            is cached, since asking again costs again and will most likely be declined again.
        fatal: no later request can succeed either (rejected key, unknown model, no quota): a run stops.
    """

    def __init__(
        self,
        message: str,
        status: int | None = None,
        reason: str = "error",
        text: str = "",
        paid: bool = False,
        fatal: bool = False,
    ):
        super().__init__(message)
        self.status = status
        self.reason = reason
        self.text = text
        self.paid = paid
        self.fatal = fatal


def image_bytes(image: ImageInput, jpeg_quality: int = 90) -> bytes:
    """Encoded bytes of an image: bytes pass through unchanged, a PIL image becomes a JPEG (PNG if it has alpha)."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        return bytes(image)
    buffer = io.BytesIO()
    if image.mode in ("RGBA", "LA") or (image.mode == "P" and "transparency" in image.info):
        image.save(buffer, format="PNG")
    else:
        image.convert("RGB").save(buffer, format="JPEG", quality=jpeg_quality)
    return buffer.getvalue()


def image_mime_type(data: bytes) -> str:
    """MIME type of encoded image bytes from their magic number."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "image/png"
    if data.startswith(b"\xff\xd8\xff"):
        return "image/jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp"
    if data[:6] in (b"GIF87a", b"GIF89a"):
        return "image/gif"
    if data[4:12] in (b"ftypheic", b"ftypheix", b"ftypmif1"):
        return "image/heic"
    raise VlmBackendError("image is not PNG, JPEG, WebP, GIF or HEIC (unknown file signature)")


def images_digest(images: list[bytes]) -> str:
    """SHA-256 over the encoded images, in order (the image part of a cache key)."""
    digest = hashlib.sha256()
    for data in images:
        digest.update(hashlib.sha256(data).digest())
    return digest.hexdigest()


KEY_VARIABLES = ("OPENAI_API_KEY", "OPENAI_ADMIN_KEY", "GEMINI_API_KEY", "GOOGLE_API_KEY")
"""Environment variables holding provider API keys: their values are redacted from everything written."""
_MIN_SECRET_LENGTH = 8
_MIN_ECHO_LENGTH = 4
"""In an error message, a secret's first characters, this many or more, count as an echo of it."""


def redact(text: str, secrets: Sequence[str | None], echoes: bool = False) -> str:
    """``text`` with every secret (API keys) replaced by ``***`` so it is safe to log, raise or store.

    ``echoes`` (error messages): partial echoes go too. Providers answer a wrong key with its first
    characters and a masked rest (``Incorrect API key provided: sk-loo*****3F1``), so any
    :data:`_MIN_ECHO_LENGTH` or more leading characters of a secret, and its last four after a run of
    ``*``, are replaced as well. Not for answers: four letters of a key may be part of a real label.
    """
    import re

    for secret in secrets:
        if not secret or len(secret) < _MIN_SECRET_LENGTH:
            continue
        text = text.replace(secret, "***")
        if not echoes:
            continue
        for k in range(len(secret) - 1, _MIN_ECHO_LENGTH - 1, -1):
            if secret[:k] in text:
                text = text.replace(secret[:k], "***")
        text = re.sub(r"\*{3,}" + re.escape(secret[-4:]), "***", text)
    return text


def known_secrets(extra: list[str | None] | None = None) -> list[str]:
    """The API keys this process knows: the provider variables' values and ``extra`` (a named variable's)."""
    values = [os.environ.get(name, "").strip() for name in KEY_VARIABLES] + list(extra or [])
    return sorted({v for v in values if v and len(v) >= _MIN_SECRET_LENGTH}, key=len, reverse=True)


def redact_response(response: VlmResponse, secrets: list[str]) -> VlmResponse:
    """``response`` with every secret removed from its text, model name and metadata (a server may echo keys)."""
    if not secrets:
        return response

    def clean(value: Any) -> Any:
        if isinstance(value, str):
            return redact(value, list(secrets))
        if isinstance(value, dict):
            return {clean(k): clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    return VlmResponse(
        text=clean(response.text),
        model=clean(response.model),
        latency_s=response.latency_s,
        input_tokens=response.input_tokens,
        output_tokens=response.output_tokens,
        finish_reason=clean(response.finish_reason),
        raw_metadata=clean(response.raw_metadata),
    )


def is_official_endpoint(url: str, hosts: frozenset[str]) -> bool:
    """Whether ``url`` is ``https://`` on one of a provider's own ``hosts`` (default port)."""
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(url.strip())
        port = parts.port
    except ValueError:
        return False
    return parts.scheme == "https" and (parts.hostname or "").lower() in hosts and port in (None, 443)


def endpoint_key(
    url: str, official_hosts: frozenset[str], provider_variables: tuple[str, ...], api_key_env: str | None
) -> str | None:
    """The API key to send to ``url``, or None to send none.

    A provider's key (``provider_variables``) goes only to that provider's own endpoint
    (``official_hosts``, https). A custom server gets a key only from the variable the user names
    (``api_key_env``): a local or third-party server never receives the real provider key by accident.
    """
    if api_key_env is not None:
        name = api_key_env.strip()
        value = os.environ.get(name, "").strip() if name else ""
        if not value:
            raise VlmBackendError(f"--api-key-env {api_key_env}: that environment variable is not set (or is empty)")
        return value
    if not is_official_endpoint(url, official_hosts):
        return None
    for name in provider_variables:
        value = os.environ.get(name, "").strip()
        if value:
            return value
    return None


def parse_retry_after(value: str | None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or an HTTP date); None if absent/bad."""
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when.tzinfo is None:
            when = when.replace(tzinfo=datetime.UTC)
        seconds = (when - datetime.datetime.now(datetime.UTC)).total_seconds()
    if not math.isfinite(seconds):
        return None
    return max(0.0, seconds)


def transport_exceptions() -> tuple[tuple[type[BaseException], ...], tuple[type[BaseException], ...]]:
    """(timeout, transport) exception classes of the HTTP clients the SDKs use: ``httpx`` and/or ``httpx2``."""
    timeouts: list[type[BaseException]] = []
    transports: list[type[BaseException]] = []
    for name in ("httpx", "httpx2"):
        try:
            module = __import__(name)
        except ImportError:
            continue
        timeouts.append(module.TimeoutException)
        transports.append(module.TransportError)
    return tuple(timeouts), tuple(transports)
