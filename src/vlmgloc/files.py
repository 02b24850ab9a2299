"""Reading the YAML and JSON files of the project with ``path:line`` errors, in one place.

Every reader of a settings, dataset, map, manifest or boxes file goes through :func:`read_mapping`,
so a broken file always gives the same kind of message (``path:line: not valid YAML: ...``) in the
error type of the reader's layer.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import yaml

from vlmgloc.errors import VlmGlocError

__all__ = ["read_mapping"]


def read_mapping(
    path: str | Path,
    error_type: type[VlmGlocError],
    *,
    what: str = "file",
    empty_ok: bool = False,
    file_format: Literal["yaml", "json"] | None = None,
) -> dict[str, Any]:
    """The top-level mapping of a YAML file, or of a JSON file (``.json``), as a dict.

    Args:
        path: the file.
        error_type: the :class:`VlmGlocError` subclass to raise.
        what: the file's name in messages (``"config file"`` -> ``config file not found``).
        empty_ok: an empty YAML file is ``{}`` instead of an error.
        file_format: ``"yaml"`` or ``"json"`` whatever the suffix (default: JSON for ``.json``, else YAML).

    Raises:
        error_type: the file is missing, unreadable, not UTF-8, not valid YAML/JSON (with its line), nested
            too deeply, or not a mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise error_type(f"{what} not found", path=path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as error:
        raise error_type(
            f"not UTF-8 text (byte 0x{error.object[error.start]:02x} at offset {error.start})", path=path
        ) from None
    except OSError as error:
        raise error_type(f"cannot read: {type(error).__name__}", path=path) from None
    data: Any
    try:
        if (file_format or ("json" if path.suffix.lower() == ".json" else "yaml")) == "json":
            kind = "a JSON object"
            try:
                data = json.loads(text)
            except json.JSONDecodeError as error:
                raise error_type(f"not valid JSON ({error.msg})", path=path, line=error.lineno) from None
        else:
            kind = "a mapping"
            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError as error:
                mark = getattr(error, "problem_mark", None)
                raise error_type(
                    f"not valid YAML: {getattr(error, 'problem', None) or error}",
                    path=path,
                    line=None if mark is None else mark.line + 1,
                ) from None
    except RecursionError:
        raise error_type("nested too deeply", path=path) from None
    if data is None and empty_ok:
        return {}
    if not isinstance(data, dict):
        raise error_type(f"{what} must be {kind}, got {type(data).__name__}", path=path)
    return data
