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
    return load_encoder(EncoderConfig(backend="torch"))


@pytest.fixture(scope="module")
def minilm_onnx():
    return load_encoder(EncoderConfig(backend="onnx"))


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
    assert load_encoder(EncoderConfig(backend="torch"))._model is minilm._model  # cached per process: no second load


def test_lora_adapter_folder(minilm, tmp_path):
    from peft import LoraConfig, get_peft_model

    base = minilm._model[0].auto_model
    lora = LoraConfig(r=4, lora_alpha=8, target_modules=["query", "value"], init_lora_weights=False)
    peft_model = get_peft_model(base, lora)
    peft_model.save_pretrained(str(tmp_path / "adapter"))
    peft_model.unload()
    (tmp_path / "adapter" / "manifest.json").write_text(json.dumps({"base_model": "all-MiniLM-L6-v2"}))
    tuned = load_encoder(EncoderConfig(adapter=str(tmp_path / "adapter"), backend="torch"))
    assert tuned.fingerprint == "all-MiniLM-L6-v2+lora:" + adapter_fingerprint(tmp_path / "adapter")
    text = ["yellow metal flammables cabinet"]
    a, b = minilm.encode(text)[0], tuned.encode(text)[0]
    assert abs(np.linalg.norm(b) - 1.0) < 1e-5 and float(a @ b) < 0.9999
    assert np.allclose(minilm.encode(text)[0], a)  # the base model was not changed by the adapter
    (tmp_path / "adapter" / "manifest.json").write_text(json.dumps({"base_model": "bert-base-uncased"}))
    with pytest.raises(EncoderError, match="base model"):
        load_encoder(EncoderConfig(adapter=str(tmp_path / "adapter"), backend="torch"))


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
    np.testing.assert_array_equal(
        again.encode(["blue door", "green bin"]), HashingEncoder().encode(["blue door", "green bin"])
    )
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


@pytest.mark.parametrize("native", ["0", "1"], ids=["fp32-cpu", "bf16-cpu"])
def test_precision_resolution(native, monkeypatch):
    from vlmgloc.semantic.encoder import NATIVE_BF16_ENV, PRECISIONS, native_bf16_cpu, resolve_precision

    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    assert native_bf16_cpu() is (native == "1")
    assert PRECISIONS == ("auto", "fp32", "bf16", "fp16")
    assert resolve_precision("auto", "cpu") == ("bf16" if native == "1" else "fp32")
    assert resolve_precision("auto", "cuda:0") == "fp16"
    assert [resolve_precision(p, "cpu") for p in ("fp32", "BF16", "fp16")] == ["fp32", "bf16", "fp16"]
    with pytest.raises(EncoderError, match="unknown encoder precision 'int8'"):
        resolve_precision("int8", "cpu")
    with pytest.raises(EncoderError, match="fp32 only"):
        load_encoder(EncoderConfig(model="hashing", precision="bf16"))
    assert load_encoder(EncoderConfig(model="hashing", precision="auto")).precision == "fp32"


def test_native_bf16_detection_and_its_override(monkeypatch):
    """Unset: torch's CPU feature check decides; a value other than 1/0 is a clear error."""
    import torch

    from vlmgloc.semantic.encoder import NATIVE_BF16_ENV, native_bf16_cpu

    monkeypatch.delenv(NATIVE_BF16_ENV)
    assert native_bf16_cpu() is bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    monkeypatch.setenv(NATIVE_BF16_ENV, "maybe")
    with pytest.raises(EncoderError, match="VLMGLOC_NATIVE_BF16 must be 1 or 0"):
        native_bf16_cpu()


def test_cache_keeps_precisions_apart(tmp_path):
    """A bf16 embedding is never served for an fp32 request (or back); fp32 keeps the old key."""
    from vlmgloc.semantic.encoder import CachedEncoder, EmbeddingCache, cache_key_of

    class ScaledEncoder(HashingEncoder):
        """A stand-in low-precision encoder whose rows differ from the fp32 ones."""

        def __init__(self, precision: str):
            super().__init__()
            self.precision = precision

        def encode(self, texts, progress=False):
            out = super().encode(texts, progress)
            return out[:, ::-1].copy() if self.precision == "bf16" else out

    cache = EmbeddingCache(tmp_path / "emb.sqlite")
    fp32, bf16 = CachedEncoder(ScaledEncoder("fp32"), cache), CachedEncoder(ScaledEncoder("bf16"), cache)
    assert cache_key_of(fp32) == fp32.fingerprint and cache_key_of(bf16) == f"{bf16.fingerprint}@bf16"
    assert fp32.fingerprint == bf16.fingerprint and bf16.precision == "bf16"
    a = fp32.encode(["red chair"])
    b = bf16.encode(["red chair"])
    np.testing.assert_array_equal(b, a[:, ::-1])
    np.testing.assert_array_equal(fp32.encode(["red chair"]), a)


LAB_SCENES = [
    "[Quasi-Static] black mesh office chair, [Static] grey metal filing cabinet, [Static] white door",
    "[Quasi-Static] blue recycling bin, [Static] glass window, [Static] wooden bookshelf with binders",
    "[Static] stainless steel refrigerator, [Static] microwave oven on a counter, [Quasi-Static] coffee maker",
    "[Static] large whiteboard with writing, [Quasi-Static] grey office chair, [Static] ceiling projector screen",
    "[Quasi-Static] computer monitor on a desk, [Quasi-Static] black keyboard, [Static] beige cubicle partition",
    "[Static] red fire extinguisher on the wall, [Static] exit sign above a door, [Static] light switch",
    "[Quasi-Static] potted green plant, [Static] glass window, [Quasi-Static] round wooden table",
    "[Static] laser printer on a cabinet, [Quasi-Static] cardboard box, [Static] metal shelving unit",
]


def scene_sample() -> tuple[list[str], list[str]]:
    """Map-like strings (pairs of scenes) and query-like strings (single scenes, items dropped)."""
    database = [f"{a}, {b}" for i, a in enumerate(LAB_SCENES) for b in LAB_SCENES[i + 1 :]]
    queries = [", ".join(s.split(", ")[k : k + 2]) for s in LAB_SCENES for k in (0, 1)]
    return database, queries


def test_low_precision_matches_fp32_embeddings_and_retrieval(minilm):
    """Parity of bf16 (autocast) with fp32: cosine per string and the top-10 retrieved strings."""
    from vlmgloc.semantic.encoder import SentenceTransformerEncoder

    precision = "bf16"

    ref = SentenceTransformerEncoder(minilm.model_path, minilm.name, precision="fp32")
    low = SentenceTransformerEncoder(minilm.model_path, minilm.name, precision=precision)
    assert low._model is ref._model and low.fingerprint == ref.fingerprint and low.precision == precision
    database, queries = scene_sample()
    ref_db, low_db = ref.encode(database), low.encode(database)
    ref_q, low_q = ref.encode(queries), low.encode(queries)
    assert low_db.dtype == np.float32 and np.allclose(np.linalg.norm(low_db, axis=1), 1.0, atol=1e-5)
    assert np.min(np.sum(ref_db * low_db, axis=1)) >= 0.999
    assert np.min(np.sum(ref_q * low_q, axis=1)) >= 0.999
    ref_top = np.argsort(-(ref_q @ ref_db.T), axis=1, kind="stable")[:, :10]
    low_top = np.argsort(-(low_q @ low_db.T), axis=1, kind="stable")[:, :10]
    same = [set(a) == set(b) for a, b in zip(ref_top, low_top)]
    assert np.mean(same) >= 0.9  # 16 queries: at most one top-10 set may differ by a near tie


def test_fp16_on_cpu_matches_fp32(minilm):
    """fp16 autocast runs on a CPU too (emulated: slow, so only a few strings here)."""
    from vlmgloc.semantic.encoder import SentenceTransformerEncoder

    texts = LAB_SCENES[:3]
    ref = SentenceTransformerEncoder(minilm.model_path, minilm.name, precision="fp32").encode(texts)
    low = SentenceTransformerEncoder(minilm.model_path, minilm.name, precision="fp16").encode(texts)
    assert low.dtype == np.float32 and np.min(np.sum(ref * low, axis=1)) >= 0.999


def test_sharded_encoding_equals_one_pass(minilm):
    """Splitting a batch over worker threads (one torch thread each) gives the same rows."""
    from vlmgloc.semantic.encoder import SentenceTransformerEncoder

    database, _ = scene_sample()
    texts = database[:12] + [""] + database[12:20]
    one = SentenceTransformerEncoder(minilm.model_path, minilm.name, batch_size=4, encode_workers=1)
    two = SentenceTransformerEncoder(minilm.model_path, minilm.name, batch_size=4, encode_workers=2)
    np.testing.assert_allclose(two.encode(texts), one.encode(texts), atol=1e-5)
    assert not np.any(two.encode(texts)[12])


def test_onnx_backend_matches_torch_embeddings_and_retrieval(minilm, minilm_onnx):
    """The onnx backend (fused BERT kernels, token-length batches on worker threads) gives torch's numbers."""
    from vlmgloc.semantic.encoder import OnnxEncoder, cache_key_of

    assert isinstance(minilm_onnx, OnnxEncoder) and minilm_onnx.fingerprint == minilm.fingerprint
    assert cache_key_of(minilm_onnx) == f"{minilm.fingerprint}@onnx" and cache_key_of(minilm) == minilm.fingerprint
    database, queries = scene_sample()
    texts = database[:20] + ["", "   "] + database[20:]
    two = OnnxEncoder(minilm.model_path, minilm.name, batch_size=4, workers=2)  # several batches, two threads
    onnx_db, torch_db = two.encode(texts), minilm.encode(texts)
    assert not np.any(onnx_db[20:22]) and onnx_db.dtype == np.float32
    np.testing.assert_allclose(onnx_db, torch_db, atol=1e-5)
    np.testing.assert_allclose(minilm_onnx.encode(texts), onnx_db, atol=1e-6)  # one batch, one thread: same rows
    ref_top = np.argsort(-(minilm.encode(queries) @ torch_db.T), axis=1, kind="stable")[:, :10]
    onnx_top = np.argsort(-(two.encode(queries) @ onnx_db.T), axis=1, kind="stable")[:, :10]
    assert all(set(a) == set(b) for a, b in zip(ref_top, onnx_top))


def test_onnx_backend_keeps_lora_adapters(minilm, tmp_path):
    from peft import LoraConfig, get_peft_model

    base = minilm._model[0].auto_model
    peft_model = get_peft_model(base, LoraConfig(r=4, lora_alpha=8, target_modules=["query"], init_lora_weights=False))
    peft_model.save_pretrained(str(tmp_path / "adapter"))
    peft_model.unload()
    (tmp_path / "adapter" / "manifest.json").write_text(json.dumps({"base_model": "all-MiniLM-L6-v2"}))
    text = ["yellow metal flammables cabinet", "[Static] white door"]
    onnx = load_encoder(EncoderConfig(adapter=str(tmp_path / "adapter"), backend="onnx", embedding_cache="off"))
    tuned = load_encoder(EncoderConfig(adapter=str(tmp_path / "adapter"), backend="torch", embedding_cache="off"))
    assert onnx.fingerprint == tuned.fingerprint
    np.testing.assert_allclose(onnx.encode(text), tuned.encode(text), atol=1e-5)
    assert float(np.min(np.sum(onnx.encode(text) * minilm.encode(text), axis=1))) < 0.9999  # the adapter is in


@pytest.mark.parametrize("native", ["0", "1"], ids=["fp32-cpu", "bf16-cpu"])
def test_backend_resolution(native, monkeypatch):
    from vlmgloc.semantic.encoder import NATIVE_BF16_ENV, resolve_backend, resolve_precision

    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    precision = resolve_precision("auto", "cpu")
    assert resolve_backend("auto", precision, "cpu") == ("torch" if native == "1" else "onnx")
    assert resolve_backend("auto", "fp16", "cuda:0") == "torch"
    assert resolve_backend("TORCH", precision, "cpu") == "torch"
    with pytest.raises(EncoderError, match="backend onnx runs fp32 on a CPU"):
        resolve_backend("onnx", "bf16", "cpu")
    with pytest.raises(EncoderError, match="unknown encoder backend 'tensorrt'"):
        resolve_backend("tensorrt", "fp32", "cpu")
