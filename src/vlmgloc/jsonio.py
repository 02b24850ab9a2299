"""The one way vlmgloc writes JSON: NaN/inf become ``null``, numpy values become Python ones, files atomically.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default (not JSON: other readers reject the
file) and raises for them with ``allow_nan=False`` (after all the work that produced them). Every
JSON file and line the project writes goes through :func:`dumps_json`, so a NaN scan range or a
NaN metric becomes ``null`` instead of either failure; :func:`atomic_file` (and :func:`atomic_write_text`)
writes a file through a uniquely named temporary file in the same folder and an atomic rename, so a crash leaves
the old file or the new one, never half of one, and two writers never share a temporary file.
A rewritten file keeps its permission bits and, where the OS allows, its owner and group
(:func:`replace_keeping_attributes`); a path that is a symbolic link is written through: the file it
points to is replaced and the link stays.
"""

from __future__ import annotations

import json
import logging
import math
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "json_safe",
    "dumps_json",
    "atomic_file",
    "atomic_write_text",
    "write_json",
    "write_target",
    "replace_keeping_attributes",
]

log = logging.getLogger(__name__)


def write_target(path: str | Path) -> Path:
    """Where a write to ``path`` goes: the file a symbolic link points to (the link is kept), else ``path``."""
    path = Path(path)
    return path.resolve() if path.is_symlink() else path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def replace_keeping_attributes(tmp: str | Path, path: str | Path) -> None:
    """``os.replace(tmp, path)`` after giving ``tmp`` the mode, owner and group of the ``path`` it replaces.

    ``tempfile.mkstemp`` makes files 0600; without this a rewrite would take the group's and others'
    read access away. A new file gets ``0666`` minus the umask, as ``open`` would give it. An owner
    this process may not set (another user's file) is logged, and the group is kept where it can be.
    """
    try:
        before = os.stat(path)
    except FileNotFoundError:
        os.chmod(tmp, 0o666 & ~_umask())
    else:
        os.chmod(tmp, stat.S_IMODE(before.st_mode))
        mine = os.stat(tmp)
        if (mine.st_uid, mine.st_gid) != (before.st_uid, before.st_gid):
            try:
                os.chown(tmp, before.st_uid, before.st_gid)
            except PermissionError:
                try:
                    os.chown(tmp, -1, before.st_gid)
                except PermissionError:
                    pass
                log.warning("%s: rewritten by uid %d; it was owned by uid %d", path, mine.st_uid, before.st_uid)
    os.replace(tmp, path)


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


@contextmanager
def atomic_file(
    path: str | Path, mode: str = "wb", encoding: str | None = None, errors: str | None = None
) -> Iterator[IO[Any]]:
    """A unique temporary file beside ``path``, open for writing: on a clean exit it is fsynced and
    renamed over ``path`` (keeping its mode and owner; through a symbolic link the target); on an
    error it is removed and ``path`` is left as it was."""
    path = write_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, mode, encoding=encoding, errors=errors) as out:
            yield out
            out.flush()
            os.fsync(out.fileno())
        replace_keeping_attributes(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8", errors: str = "strict") -> Path:
    """Write ``text`` to ``path`` through a unique temporary file, fsync and an atomic rename.

    ``errors="surrogateescape"`` writes back undecodable bytes read with the same handler unchanged.
    The file keeps its mode and owner; through a symbolic link the target is replaced (returned).
    """
    with atomic_file(path, "w", encoding=encoding, errors=errors) as out:
        out.write(text)
    return write_target(path)


def write_json(path: str | Path, value: Any, *, indent: int | None = 1, sort_keys: bool = False) -> Path:
    """Write ``value`` as a NaN-safe JSON file, atomically (see :func:`atomic_write_text`)."""
    return atomic_write_text(path, dumps_json(value, indent=indent, sort_keys=sort_keys) + "\n")
