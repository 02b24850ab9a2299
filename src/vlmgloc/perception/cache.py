"""An on-disk SQLite cache of VLM answers, so no paid request is ever made twice.

An entry is keyed by SHA-256 over (images digest, prompt digest, model, back-end parameters as
sorted JSON). Each write is its own transaction in WAL mode, so a run killed at any moment leaves
every finished answer readable and nothing half-written; one connection behind a lock serves all
worker threads. Refusals (safety stops and other permanent answers from the model) are stored too:
they were paid for. Secrets are never part of a key or an entry (back ends keep keys to themselves).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlmgloc.errors import VlmBackendError
from vlmgloc.jsonio import dumps_json
from vlmgloc.perception.vlm.base import VlmResponse

__all__ = ["VlmCache", "CacheEntry", "cache_key"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS answers (
    key TEXT PRIMARY KEY,
    backend TEXT NOT NULL,
    model TEXT NOT NULL,
    images_digest TEXT NOT NULL,
    prompt_digest TEXT NOT NULL,
    parameters TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('response', 'refusal')),
    payload TEXT NOT NULL,
    created REAL NOT NULL
)
"""


def cache_key(images_digest: str, prompt_digest: str, model: str, parameters: dict[str, Any]) -> str:
    """The cache key of one request (parameters as sorted JSON, so dict order never matters)."""
    blob = json.dumps(
        {"images": images_digest, "prompt": prompt_digest, "model": model, "parameters": parameters},
        sort_keys=True,
        separators=(",", ":"),
        default=str,
    )
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class CacheEntry:
    """A stored answer: a response, or a refusal (``reason``, ``message`` and any partial ``text``)."""

    response: VlmResponse | None = None
    reason: str | None = None
    message: str | None = None
    text: str = ""

    @property
    def refused(self) -> bool:
        return self.response is None


class VlmCache:
    """The SQLite answer cache at ``path`` (created with its folder if missing)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn = sqlite3.connect(str(self.path), timeout=30.0, check_same_thread=False, isolation_level=None)
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            self._conn.execute(_SCHEMA)
        except (sqlite3.Error, OSError) as error:
            raise VlmBackendError(f"cannot open the VLM answer cache: {error}", path=self.path) from None
        self._lock = threading.Lock()

    def __enter__(self) -> VlmCache:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def __len__(self) -> int:
        with self._lock:
            return int(self._conn.execute("SELECT COUNT(*) FROM answers").fetchone()[0])

    def __contains__(self, key: str) -> bool:
        return self.get(key) is not None

    def get(self, key: str) -> CacheEntry | None:
        """The stored entry for ``key``, or None."""
        with self._lock:
            row = self._conn.execute("SELECT kind, payload FROM answers WHERE key = ?", (key,)).fetchone()
        if row is None:
            return None
        kind, payload = row
        try:
            data = json.loads(payload)
            if kind == "response":
                return CacheEntry(response=VlmResponse.from_dict(data))
            return CacheEntry(
                reason=str(data["reason"]), message=str(data.get("message", "")), text=str(data.get("text", ""))
            )
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            return None

    def _write(
        self,
        key: str,
        backend: str,
        model: str,
        images_digest: str,
        prompt_digest: str,
        parameters: dict[str, Any],
        kind: str,
        payload: dict[str, Any],
    ) -> None:
        row = (
            key,
            backend,
            model,
            images_digest,
            prompt_digest,
            dumps_json(parameters, sort_keys=True, default=str),
            kind,
            dumps_json(payload, sort_keys=True, default=str),
            time.time(),
        )
        with self._lock:
            try:
                self._conn.execute("BEGIN IMMEDIATE")
                self._conn.execute("INSERT OR REPLACE INTO answers VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", row)
                self._conn.execute("COMMIT")
            except sqlite3.Error as error:
                if self._conn.in_transaction:
                    self._conn.execute("ROLLBACK")
                raise VlmBackendError(f"cannot write to the VLM answer cache: {error}", path=self.path) from None

    def put_response(
        self,
        key: str,
        response: VlmResponse,
        *,
        backend: str,
        images_digest: str,
        prompt_digest: str,
        parameters: dict[str, Any],
        model: str,
    ) -> None:
        """Store a model answer (whatever its text: the parser decides later what it is worth)."""
        self._write(key, backend, model, images_digest, prompt_digest, parameters, "response", response.to_dict())

    def put_refusal(
        self,
        key: str,
        reason: str,
        message: str,
        text: str,
        *,
        backend: str,
        images_digest: str,
        prompt_digest: str,
        parameters: dict[str, Any],
        model: str,
    ) -> None:
        """Store a paid-for refusal (safety stop, content filter) so it is not asked again."""
        self._write(
            key,
            backend,
            model,
            images_digest,
            prompt_digest,
            parameters,
            "refusal",
            {"reason": reason, "message": message, "text": text},
        )

    def delete(self, key: str) -> None:
        with self._lock:
            self._conn.execute("DELETE FROM answers WHERE key = ?", (key,))
