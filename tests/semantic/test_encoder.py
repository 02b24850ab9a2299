"""Encoders: the hashing test encoder, the packaged MiniLM (one load) and a LoRA adapter folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vlmgloc.config import EncoderConfig
from vlmgloc.errors import EncoderError
from vlmgloc.semantic.encoder import HashingEncoder, TextEncoder, adapter_fingerprint, load_encoder


def test_hashing_encoder_is_deterministic_and_normalized():
    enc = HashingEncoder()
    a = enc.encode(["Red chair near the door", "", "red CHAIR near the door"])
    assert a.shape == (3, 384) and a.dtype == np.float32
    assert np.allclose(np.linalg.norm(a[[0, 2]], axis=1), 1.0) and not np.any(a[1])
    assert np.array_equal(a[0], a[2])
    assert isinstance(enc, TextEncoder)
    assert load_encoder(EncoderConfig(model="hashing")).fingerprint == enc.fingerprint


def test_unknown_model_is_a_clear_error(tmp_path):
    with pytest.raises(EncoderError, match="unknown encoder model"):
        load_encoder(EncoderConfig(model=str(tmp_path / "nope")))
    with pytest.raises(EncoderError, match="missing adapter_config.json"):
        adapter_fingerprint(tmp_path)


@pytest.fixture(scope="module")
def minilm():
    return load_encoder(EncoderConfig())


def test_minilm_semantic_neighbours(minilm):
    texts = [
        "[Quasi-Static] black mesh office chair with wheels",
        "[Quasi-Static] black office chair with a mesh back",
        "[Static] stainless steel refrigerator in a kitchen",
        "",
    ]
    emb = minilm.encode(texts)
    assert emb.shape == (4, 384) and emb.dtype == np.float32
    assert np.allclose(np.linalg.norm(emb[:3], axis=1), 1.0, atol=1e-5) and not np.any(emb[3])
    sims = emb @ emb.T
    assert sims[0, 1] > sims[0, 2] + 0.2
    assert minilm.name == "all-MiniLM-L6-v2" and minilm.fingerprint == "all-MiniLM-L6-v2"
    assert load_encoder(EncoderConfig())._model is minilm._model  # cached per process: no second load


def test_lora_adapter_folder(minilm, tmp_path):
    from peft import LoraConfig, get_peft_model

    base = minilm._model[0].auto_model
    lora = LoraConfig(r=4, lora_alpha=8, target_modules=["query", "value"], init_lora_weights=False)
    peft_model = get_peft_model(base, lora)
    peft_model.save_pretrained(str(tmp_path / "adapter"))
    peft_model.unload()
    (tmp_path / "adapter" / "manifest.json").write_text(json.dumps({"base_model": "all-MiniLM-L6-v2"}))
    tuned = load_encoder(EncoderConfig(adapter=str(tmp_path / "adapter")))
    assert tuned.fingerprint == "all-MiniLM-L6-v2+lora:" + adapter_fingerprint(tmp_path / "adapter")
    text = ["yellow metal flammables cabinet"]
    a, b = minilm.encode(text)[0], tuned.encode(text)[0]
    assert abs(np.linalg.norm(b) - 1.0) < 1e-5 and float(a @ b) < 0.9999
    assert np.allclose(minilm.encode(text)[0], a)  # the base model was not changed by the adapter
    (tmp_path / "adapter" / "manifest.json").write_text(json.dumps({"base_model": "bert-base-uncased"}))
    with pytest.raises(EncoderError, match="base model"):
        load_encoder(EncoderConfig(adapter=str(tmp_path / "adapter")))


def test_embedding_cache_returns_the_same_rows_and_skips_known_texts(tmp_path):
    from vlmgloc.semantic.encoder import CachedEncoder, EmbeddingCache, HashingEncoder

    class CountingEncoder(HashingEncoder):
        def __init__(self):
            super().__init__()
            self.seen: list[str] = []

        def encode(self, texts, progress=False):
            self.seen.extend(texts)
            return super().encode(texts, progress)

    inner = CountingEncoder()
    cached = CachedEncoder(inner, EmbeddingCache(tmp_path / "emb.sqlite"))
    texts = ["red chair", "blue door", "red chair", ""]
    first = cached.encode(texts)
    np.testing.assert_array_equal(first, HashingEncoder().encode(texts))
    again = CachedEncoder(CountingEncoder(), EmbeddingCache(tmp_path / "emb.sqlite"))
    np.testing.assert_array_equal(again.encode(["blue door", "green bin"]), HashingEncoder().encode(["blue door", "green bin"]))
    assert again.inner.seen == ["green bin"]
    assert cached.fingerprint == inner.fingerprint


def test_cache_path_resolution(monkeypatch, tmp_path):
    from vlmgloc.config import EncoderConfig
    from vlmgloc.semantic.encoder import default_cache_path

    assert default_cache_path(EncoderConfig(embedding_cache="off")) is None
    assert default_cache_path(EncoderConfig(embedding_cache=str(tmp_path / "a.sqlite"))) == tmp_path / "a.sqlite"
    monkeypatch.setenv("VLMGLOC_EMBEDDING_CACHE", str(tmp_path / "b.sqlite"))
    assert default_cache_path(EncoderConfig()) == tmp_path / "b.sqlite"
    monkeypatch.delenv("VLMGLOC_EMBEDDING_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_path(EncoderConfig()) == tmp_path / "vlmgloc" / "embeddings.sqlite"
