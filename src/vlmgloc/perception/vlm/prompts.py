"""The paper's two annotation prompts (Appendix I, verbatim, package data) and their JSON schemas.

``lab`` asks for a JSON array of ``{"box", "label", "perm", "conf"}`` over a whole frame; ``grocery``
asks for ``{"products": [...], "suitable_for_localization": bool}`` over a grid of ``{n}`` labelled
product crops. A prompt file given by the user replaces the packaged text; ``{n}`` is the only
placeholder (the prompts hold literal JSON braces, so ``str.format`` is never used).
"""

from __future__ import annotations

import copy
import hashlib
from importlib import resources
from pathlib import Path
from typing import Any

from vlmgloc.categories import Domain
from vlmgloc.errors import ConfigError

__all__ = [
    "DOMAINS",
    "REASK_SUFFIX",
    "default_prompt",
    "load_prompt",
    "render_prompt",
    "prompt_digest",
    "response_schema",
]

DOMAINS: tuple[Domain, ...] = tuple(Domain)

REASK_SUFFIX = (
    "\n\nYour previous answer could not be read as the JSON requested above. "
    "Answer again with ONLY valid, complete JSON in exactly that format. No markdown fences, no commentary."
)
"""Appended to the prompt for the single re-ask after an answer that nothing could be parsed from."""


def _check_domain(domain: str) -> None:
    if domain not in DOMAINS:
        raise ConfigError(f"unknown domain '{domain}' (choose from {', '.join(DOMAINS)})")


def default_prompt(domain: str) -> str:
    """The packaged prompt for ``domain`` (Appendix I of the paper, byte for byte)."""
    _check_domain(domain)
    return resources.files("vlmgloc").joinpath("prompts", f"{domain}.txt").read_text(encoding="utf-8")


def load_prompt(domain: str, path: str | Path | None = None) -> str:
    """The prompt template: the file at ``path`` if given, else the packaged default."""
    _check_domain(domain)
    if path is None:
        return default_prompt(domain)
    path = Path(path)
    if not path.is_file():
        raise ConfigError("prompt file not found", path=path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(f"prompt file is not UTF-8 text ({error.reason})", path=path) from None
    if not text.strip():
        raise ConfigError("prompt file is empty", path=path)
    return text


def render_prompt(template: str, n: int | None = None) -> str:
    """The prompt to send: ``{n}`` (grocery: number of crops in the grid) replaced where present."""
    if "{n}" in template:
        if n is None:
            raise ConfigError("this prompt has an {n} placeholder (the number of crops) but no count was given")
        return template.replace("{n}", str(int(n)))
    return template


def prompt_digest(prompt: str) -> str:
    """SHA-256 of the rendered prompt text (the prompt part of a cache key)."""
    return hashlib.sha256(prompt.encode("utf-8")).hexdigest()


_NULLABLE_STRING: dict[str, Any] = {"anyOf": [{"type": "string"}, {"type": "null"}]}

_LAB_OBJECT: dict[str, Any] = {
    "type": "object",
    "properties": {
        "box": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
        "label": {"type": "string"},
        "perm": {"type": "string", "enum": ["S", "QS", "D"]},
        "conf": {"type": "number"},
    },
    "required": ["box", "label", "perm", "conf"],
    "additionalProperties": False,
}

_GROCERY_PRODUCT: dict[str, Any] = {
    "type": "object",
    "properties": {
        "id": {"type": "string"},
        "product_name": {"type": "string"},
        "brand": _NULLABLE_STRING,
        "category": _NULLABLE_STRING,
        "is_blurry": {"type": "boolean"},
    },
    "required": ["id", "product_name", "brand", "category", "is_blurry"],
    "additionalProperties": False,
}


def response_schema(domain: str) -> dict[str, Any]:
    """JSON schema of the answer each prompt asks for (lab: an array of objects; grocery: an object)."""
    _check_domain(domain)
    if domain == Domain.LAB:
        return {"type": "array", "items": copy.deepcopy(_LAB_OBJECT)}
    return copy.deepcopy(
        {
            "type": "object",
            "properties": {
                "products": {"type": "array", "items": _GROCERY_PRODUCT},
                "suitable_for_localization": {"type": "boolean"},
            },
            "required": ["products", "suitable_for_localization"],
            "additionalProperties": False,
        }
    )
