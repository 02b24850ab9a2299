"""One tiny real LoRA training on a small world: the loss goes down, the adapter round-trips through
load_encoder and differs from the frozen model, held-out metrics are saved, the CLI reports."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from vlmgloc.config import EncoderConfig, preset
from vlmgloc.semantic.finetune import MANIFEST_NAME

from ..worlds import write_dataset

TINY = {
    "max_triplets": 16,
    "batch_size": 8,
    "max_steps": 4,
    "learning_rate": 1e-3,
    "epochs": 1,
    "qs_variant_cap": 1,
    "eval_max_queries": 12,
    "negative_distance_m": 3.0,
}


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    pytest.importorskip("peft")
    pytest.importorskip("datasets")
    return write_dataset(tmp_path_factory.mktemp("room") / "room", np.random.default_rng(0))


@pytest.fixture(scope="module", params=["0", "1"], ids=["fp32-cpu", "bf16-cpu"])
def trained(request, room):
    """The tiny training on a CPU without native bf16 (auto: fp32) and with it (auto: bf16), forced, so
    every machine runs both precision paths; the setting stays on for the module's tests of that param."""
    from vlmgloc.semantic.encoder import NATIVE_BF16_ENV
    from vlmgloc.semantic.finetune import finetune

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(NATIVE_BF16_ENV, request.param)
        root = room
        config = preset("lab", finetune=TINY)
        folder = root.parent / f"lora-{request.param}"
        result = finetune(root, folder, config, progress=False, evaluate_test=False)
        yield root, config, result


def test_training_lowers_the_triplet_loss_and_records_it(trained):
    _, _, result = trained
    training = result.manifest["training"]
    assert training["steps"] == 4
    assert training["loss_after"] < training["loss_before"]
    assert len(training["loss_history"]) == 4
    assert training["median_step_s"] > 0
    assert 0.0 <= training["padding_share"] < 0.5
    assert result.manifest["triplets"]["triplets"] <= 16
    assert "query_map" in result.manifest["triplets"]["by_kind"]


def test_adapter_folder_loads_in_the_encoder_and_reproduces_the_trained_model(trained):
    from vlmgloc.semantic.encoder import adapter_fingerprint, load_encoder, native_bf16_cpu, roundtrip_tolerance
    from vlmgloc.semantic.finetune import encode_with

    _, _, result = trained
    folder = result.adapter
    assert {"adapter_config.json", "adapter_model.safetensors", MANIFEST_NAME} <= {p.name for p in folder.iterdir()}
    manifest = json.loads((folder / MANIFEST_NAME).read_text())
    assert manifest["base_model"] == "all-MiniLM-L6-v2"
    assert manifest["adapter_sha256"] == adapter_fingerprint(folder)
    assert len(manifest["dataset"]["data_hash"]) == 64
    assert manifest["finetune"]["rank"] == 16 and manifest["distance"] == "cosine"
    texts = ["[Quasi-Static] black mesh office chair; [Static] wooden door", "yellow flammables cabinet"]
    tuned = load_encoder(EncoderConfig(adapter=str(folder)))
    frozen = load_encoder(EncoderConfig())
    precision = "bf16" if native_bf16_cpu() else "fp32"
    assert tuned.precision == frozen.precision == manifest["roundtrip_precision"] == precision
    assert tuned.fingerprint.endswith(manifest["adapter_sha256"])
    tolerance = roundtrip_tolerance(precision)
    same_precision = encode_with(result.model, texts, precision=precision)
    np.testing.assert_allclose(tuned.encode(texts), same_precision, atol=tolerance / 2)
    assert np.abs(tuned.encode(texts) - frozen.encode(texts)).max() > 1e-4
    assert manifest["roundtrip_max_abs_diff"] < tolerance / 2


def test_roundtrip_tolerance_needs_a_resolved_precision():
    from vlmgloc.errors import EncoderError
    from vlmgloc.semantic.encoder import roundtrip_tolerance

    with pytest.raises(EncoderError, match="unknown resolved precision 'auto'"):
        roundtrip_tolerance("auto")


def test_heldout_metrics_frozen_and_tuned_are_saved(trained):
    _, _, result = trained
    heldout = result.metrics["heldout"]
    for side in ("frozen", "tuned"):
        assert 0.0 <= heldout[side]["top1"] <= heldout[side]["top10"] <= 1.0
        assert heldout[side]["n_queries"] > 0
    assert result.manifest["triplets"]["heldout_frames"] > 0


def test_finetune_command_runs_and_reports(room, tmp_path, capsys):
    from vlmgloc.cli import main

    root = room
    out = tmp_path / "cli-lora"
    code = main(
        [
            "finetune",
            str(root),
            "--out",
            str(out),
            "--max-steps",
            "1",
            "--max-triplets",
            "4",
            "--threads",
            "1",
            "--no-test-eval",
            "--no-progress",
        ]
    )
    assert code == 0
    assert (out / "adapter_model.safetensors").is_file()
    assert json.loads((out / MANIFEST_NAME).read_text())["training"]["steps"] == 1
    assert yaml.safe_load((out / "config.yaml").read_text())["finetune"]["max_triplets"] == 4  # the full record
    printed = capsys.readouterr().out
    assert "heldout retrieval" in printed and "adapter saved" in printed
    assert main(["finetune", str(tmp_path / "missing"), "--out", str(out)]) == 1
