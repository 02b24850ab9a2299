"""VLM back ends (Gemini, OpenAI-compatible, replay), prompts, retries and the cached request client.

Importing this package imports no SDK: ``google-genai`` and ``openai`` load when a back end is built.
"""

from __future__ import annotations

from typing import Any

from vlmgloc.categories import VlmBackendName, choices
from vlmgloc.errors import ConfigError
from vlmgloc.perception.vlm.base import (
    PermanentVlmError,
    TransientVlmError,
    VlmBackend,
    VlmResponse,
)

__all__ = [
    "VlmBackend",
    "VlmResponse",
    "TransientVlmError",
    "PermanentVlmError",
    "make_backend",
]


def make_backend(name: str, model: str | None = None, base_url: str | None = None, **options: Any) -> VlmBackend:
    """Build the ``gemini`` or ``openai`` back end (``replay`` needs a dataset: use ``ReplayBackend``)."""
    if name == VlmBackendName.GEMINI:
        from vlmgloc.perception.vlm.gemini import DEFAULT_GEMINI_MODEL, GeminiBackend

        return GeminiBackend(model=model or DEFAULT_GEMINI_MODEL, base_url=base_url, **options)
    if name == VlmBackendName.OPENAI:
        from vlmgloc.perception.vlm.openai_compat import DEFAULT_OPENAI_MODEL, OpenAICompatBackend

        return OpenAICompatBackend(model=model or DEFAULT_OPENAI_MODEL, base_url=base_url, **options)
    if name == VlmBackendName.REPLAY:
        raise ConfigError("the replay back end is built from a dataset: use ReplayBackend(dataset)")
    raise ConfigError(f"unknown VLM back end '{name}' (choose {choices(VlmBackendName)})")
