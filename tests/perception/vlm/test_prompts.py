"""The packaged prompts are the paper's Appendix I, byte for byte; rendering and overriding."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.perception.vlm.prompts import default_prompt, load_prompt, render_prompt, response_schema

PAPER = Path(__file__).resolve().parents[4] / "shared" / "paper" / "vlm-gloc.tex"


def test_prompts_match_the_paper_verbatim():
    if not PAPER.is_file():
        pytest.skip(f"paper not found at {PAPER}")
    tex = PAPER.read_text(encoding="utf-8")
    section = tex[tex.index(r"\label{app:gemini_prompts}") :]
    lab, grocery = re.findall(r"\\begin\{verbatim\}\n(.*?)\\end\{verbatim\}", section, re.S)
    assert default_prompt("lab") == lab
    assert default_prompt("grocery") == grocery


def test_prompt_content_landmarks():
    lab = default_prompt("lab")
    assert lab.startswith("Detect all distinct objects in this lab/office image.")
    assert '[{"box": [y1, x1, y2, x2], "label": "brief identity", "perm": "S/QS/D", "conf": 0.9}]' in lab
    grocery = default_prompt("grocery")
    assert "a grid of {n} product images" in grocery and grocery.rstrip().endswith("No markdown fences.")


def test_render_replaces_only_n():
    text = render_prompt(default_prompt("grocery"), n=17)
    assert "a grid of 17 product images" in text and "{n}" not in text
    assert '"id": "C0",' in text
    assert render_prompt(default_prompt("lab")) == default_prompt("lab")
    with pytest.raises(ConfigError, match="placeholder"):
        render_prompt(default_prompt("grocery"))


def test_prompt_file_overrides(tmp_path):
    path = tmp_path / "mine.txt"
    path.write_text("Describe {n} crops as JSON.")
    assert render_prompt(load_prompt("grocery", path), n=3) == "Describe 3 crops as JSON."
    with pytest.raises(ConfigError, match="not found"):
        load_prompt("lab", tmp_path / "missing.txt")
    (tmp_path / "empty.txt").write_text("  \n")
    with pytest.raises(ConfigError, match="empty"):
        load_prompt("lab", tmp_path / "empty.txt")
    with pytest.raises(ConfigError, match="unknown domain"):
        load_prompt("kitchen")


def test_schemas_are_fresh_copies():
    schema = response_schema("lab")
    schema["items"]["properties"].clear()
    assert response_schema("lab")["items"]["properties"]
    assert set(response_schema("grocery")["required"]) == {"products", "suitable_for_localization"}
