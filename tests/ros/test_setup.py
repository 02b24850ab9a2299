"""build_live: the VLM key plumbing of `vlmgloc ros1` / `localize-bag` (no request is ever sent)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vlmgloc.errors import VlmBackendError
from vlmgloc.perception.vlm.openai_compat import OpenAICompatBackend
from vlmgloc.ros.params import load_node_params
from vlmgloc.ros.setup import build_live

LOCAL = "http://127.0.0.1:9/v1"  # never contacted: building the node sends nothing


def test_api_key_env_names_the_key_of_a_custom_server(tiny_lab_dataset: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("VLMGLOC_TEST_VLM_KEY", raising=False)
    with pytest.raises(VlmBackendError, match="VLMGLOC_TEST_VLM_KEY"):
        build_live(
            tiny_lab_dataset,
            load_node_params(None),
            vlm="openai",
            model="local-model",
            base_url=LOCAL,
            threaded=False,
            api_key_env="VLMGLOC_TEST_VLM_KEY",
        )
    monkeypatch.setenv("VLMGLOC_TEST_VLM_KEY", "sk-test-local")
    setup = build_live(
        tiny_lab_dataset,
        load_node_params(None),
        vlm="openai",
        model="local-model",
        base_url=LOCAL,
        threaded=False,
        api_key_env="VLMGLOC_TEST_VLM_KEY",
    )
    perceiver = setup.live.perceiver
    assert perceiver is not None and perceiver.annotator is not None
    backend = perceiver.annotator.client.backend
    assert isinstance(backend, OpenAICompatBackend)
    assert (backend.model, backend.url) == ("local-model", LOCAL)
    assert backend._client.api_key == "sk-test-local"  # the named variable's key goes to the custom server


def test_the_node_and_localize_open_the_same_setup(tiny_lab_dataset: Path):
    """One setup (open_localization): the node's query encoder is the one localize loads, the one the
    hashing map was built with, and its perceiver makes observations with that setup's builder."""
    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset
    from vlmgloc.localization import open_localization
    from vlmgloc.semantic.encoder import HashingEncoder

    node = build_live(tiny_lab_dataset, load_node_params(None), vlm="none", threaded=False)
    dataset = Dataset.open(tiny_lab_dataset)
    localize = open_localization(dataset, "vlmgloc", load_config(dataset.domain))
    assert node.semantic_map is not None and node.semantic_map.encoder_fingerprint == HashingEncoder().fingerprint
    assert node.localization.encoder.fingerprint == localize.encoder.fingerprint == HashingEncoder().fingerprint
    assert node.config.encoder.model == localize.config.encoder.model == "hashing"
    assert node.live.perceiver.builder is node.localization.builder  # one builder, one embedding memo
    amcl = build_live(tiny_lab_dataset, load_node_params(None), method="amcl", vlm="none", threaded=False)
    assert amcl.semantic_map is None and amcl.live.perceiver is None
    assert (amcl.live.update_min_d, amcl.live.update_min_a) == (0.25, 0.2)  # nav2's gate, from config.gate


def test_the_vlm_names_are_the_back_end_names_of_annotate_or_none(tiny_lab_dataset: Path):
    """One definition (VlmBackendName) for `vlmgloc annotate --backend`, make_backend and the node's --vlm."""
    from typer.testing import CliRunner

    from vlmgloc.categories import VlmBackendName
    from vlmgloc.cli import app
    from vlmgloc.errors import ConfigError

    with pytest.raises(ConfigError, match=r"unknown VLM 'bogus' \(choose gemini, openai or replay, or none\)"):
        build_live(tiny_lab_dataset, load_node_params(None), vlm="bogus", threaded=False)
    refused = CliRunner().invoke(app, ["annotate", str(tiny_lab_dataset), "--backend", "bogus"])
    assert refused.exit_code == 2 and all(name in refused.output for name in VlmBackendName)
