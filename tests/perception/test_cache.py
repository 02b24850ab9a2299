"""The SQLite answer cache: keys, round trips, refusals, persistence, concurrent writers."""

from __future__ import annotations

import sqlite3
import threading

from vlmgloc.perception.cache import VlmCache, cache_key
from vlmgloc.perception.vlm.base import VlmResponse

META = {
    "backend": "gemini",
    "images_digest": "img",
    "prompt_digest": "prm",
    "model": "m",
    "parameters": {"temperature": 0.3},
}


def response(text: str = "[]") -> VlmResponse:
    return VlmResponse(
        text=text,
        model="m-001",
        latency_s=1.25,
        input_tokens=10,
        output_tokens=3,
        finish_reason="stop",
        raw_metadata={"response_id": "r1"},
    )


def test_key_ignores_parameter_order_and_sees_every_part():
    base = cache_key("i", "p", "m", {"a": 1, "b": 2})
    assert base == cache_key("i", "p", "m", {"b": 2, "a": 1})
    assert (
        len(
            {
                base,
                cache_key("j", "p", "m", {"a": 1, "b": 2}),
                cache_key("i", "q", "m", {"a": 1, "b": 2}),
                cache_key("i", "p", "n", {"a": 1, "b": 2}),
                cache_key("i", "p", "m", {"a": 1, "b": 3}),
            }
        )
        == 5
    )


def test_round_trip_and_persistence(tmp_path):
    path = tmp_path / "sub" / "cache.sqlite"
    with VlmCache(path) as cache:
        assert cache.get("k") is None
        cache.put_response("k", response("[1]"), **META)
        cache.put_refusal("r", "safety", "Gemini stopped the answer (SAFETY)", "partial", **META)
    with VlmCache(path) as cache:
        assert len(cache) == 2 and "k" in cache
        entry = cache.get("k")
        assert entry is not None and entry.response == response("[1]")
        refusal = cache.get("r")
        assert refusal is not None and refusal.refused and refusal.reason == "safety" and refusal.text == "partial"
        mode = sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_concurrent_writers_lose_nothing(tmp_path):
    cache = VlmCache(tmp_path / "c.sqlite")

    def write(worker: int) -> None:
        for i in range(25):
            cache.put_response(f"{worker}-{i}", response(f"[{worker}, {i}]"), **META)
            assert cache.get(f"{worker}-{i}") is not None

    threads = [threading.Thread(target=write, args=(w,)) for w in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(cache) == 150
    assert cache.get("5-24").response.text == "[5, 24]"
    cache.close()


def test_an_unreadable_row_is_a_miss(tmp_path):
    path = tmp_path / "c.sqlite"
    with VlmCache(path) as cache:
        cache.put_response("k", response(), **META)
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE answers SET payload = 'not json' WHERE key = 'k'")
    with VlmCache(path) as cache:
        assert cache.get("k") is None
