"""The semantic map page: hover texts by hand, a self-contained file, and what headless Chromium shows."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from vlmgloc.cli import main
from vlmgloc.viz.drawing import OCCUPIED_RGBA, PERMANENCE_COLORS
from vlmgloc.viz.map_page import _direction_spans, cell_hover_texts

pytest.importorskip("plotly")


def test_direction_spans_wrap_around() -> None:
    assert _direction_spans([0, 1, 2, 3], 4) == "all round"
    assert _direction_spans([1], 4) == "90°"
    assert _direction_spans([7, 0, 1, 4], 8) == "180°, 315°–45°"


def test_hover_lists_each_visible_item_with_its_headings() -> None:
    xy = np.array([[1.0, 2.0], [3.0, 4.0]])
    headings = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    strings = ["", "[Static] door", "[Static] door; [Quasi-Static] <b>chair</b>"]
    index = np.array([1, 2, 0, 1, 0, 0, 0, 0], dtype=np.int32)
    texts, counts = cell_hover_texts(xy, headings, strings, index)
    assert list(counts) == [2, 0]
    assert "x 1.00, y 2.00" in texts[0] and "[Static] door <i>(270°–90°)</i>" in texts[0]
    assert "[Quasi-Static] &lt;b&gt;chair&lt;/b&gt; <i>(90°)</i>" in texts[0]  # labels are escaped
    assert texts[1].endswith("nothing")


def test_show_map_writes_a_self_contained_page(viz_lab: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "map.html"
    assert main(["show-map", str(viz_lab), "--out", str(out)]) == 0
    page = out.read_text()
    assert not re.findall(r'<script[^>]*\ssrc="https?:', page)  # plotly.js is inlined: works offline
    assert out.stat().st_size > 3_000_000
    assert "items visible" in page and "landmarks: static" in page and "data:image/png;base64," in page
    assert main(["show-map", str(viz_lab / "semantic_map"), "--out", str(tmp_path / "same.html")]) == 0
    capsys.readouterr()
    assert main(["show-map", str(tmp_path), "--out", str(tmp_path / "x.html")]) == 1
    assert "--map" in capsys.readouterr().err


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(
    chromium() is None,
    reason="headless Chromium is not installed (Debian: apt-get install chromium; `make system-deps` does it)",
)
def test_headless_chromium_shows_the_map(viz_lab: Path, tmp_path: Path) -> None:
    from PIL import Image

    page, shot = tmp_path / "map.html", tmp_path / "map.png"
    assert main(["show-map", str(viz_lab), "--out", str(page)]) == 0
    subprocess.run(
        [
            chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--window-size=1200,900",
            "--virtual-time-budget=10000",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    rgb = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3).astype(int)

    def share(color: tuple[int, int, int], tolerance: int = 6) -> float:
        return float(np.mean(np.all(np.abs(rgb - np.array(color)) <= tolerance, axis=1)))

    static = tuple(int(PERMANENCE_COLORS["S"][i : i + 2], 16) for i in (1, 3, 5))
    assert share(OCCUPIED_RGBA[:3]) > 0.01  # the walls of the occupancy map are drawn
    assert share(static, tolerance=20) > 0.0005  # and the static landmarks on it
