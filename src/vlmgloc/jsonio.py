"""The one way vlmgloc writes JSON: NaN/inf become ``null``, numpy values become Python ones, files atomically.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default (not JSON: other readers reject the
file) and raises for them with ``allow_nan=False`` (after all the work that produced them). Every
JSON file and line the project writes goes through :func:`dumps_json`, so a NaN scan range or a
NaN metric becomes ``null`` instead of either failure; :func:`atomic_write_text` writes a file
through a uniquely named temporary file in the same folder and an atomic rename, so a crash leaves
the old file or the new one, never half of one, and two writers never share a temporary file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["json_safe", "dumps_json", "atomic_write_text", "write_json"]


def json_safe(value: Any) -> Any:
    """``value`` with NaN/inf floats as None, numpy scalars/arrays as Python values, tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    return value


def dumps_json(
    value: Any,
    *,
    indent: int | None = None,
    compact: bool = True,
    ensure_ascii: bool = False,
    sort_keys: bool = False,
    default: Any = None,
) -> str:
    """Strict JSON text of ``value`` (NaN/inf written as ``null``; never ``NaN``, never an exception for them).

    ``compact`` drops the spaces after separators (one-line records such as ``frames.jsonl``).
    """
    separators = (",", ":") if compact and indent is None else None
    options: dict[str, Any] = {
        "indent": indent,
        "separators": separators,
        "ensure_ascii": ensure_ascii,
        "sort_keys": sort_keys,
        "default": default,
        "allow_nan": False,
    }
    try:  # fast path: plain JSON values only
        return json.dumps(value, **options)
    except (TypeError, ValueError):  # NaN/inf or numpy values: clean them first
        return json.dumps(json_safe(value), **options)


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8", errors: str = "strict") -> Path:
    """Write ``text`` to ``path`` through a unique temporary file, fsync and an atomic rename.

    ``errors="surrogateescape"`` writes back undecodable bytes read with the same handler unchanged.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding=encoding, errors=errors) as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, value: Any, *, indent: int | None = 1, sort_keys: bool = False) -> Path:
    """Write ``value`` as a NaN-safe JSON file, atomically (see :func:`atomic_write_text`)."""
    return atomic_write_text(path, dumps_json(value, indent=indent, sort_keys=sort_keys) + "\n")
