"""build_live: the VLM key plumbing of `vlmgloc ros1` / `localize-bag` (no request is ever sent)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vlmgloc.errors import VlmBackendError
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
    assert setup.live.perception is not None
