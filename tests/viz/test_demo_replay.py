"""The demo's replay GIF: one run localized again from an evaluation folder and animated."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from PIL import Image

from vlmgloc.config import load_config, save_config
from vlmgloc.errors import ConfigError
from vlmgloc.viz.demo_replay import write_demo_replay

pytest.importorskip("matplotlib")


def test_demo_replay_from_an_evaluation_folder(viz_lab: Path, tmp_path: Path) -> None:
    evaluation = tmp_path / "lab"
    shutil.copytree(viz_lab / "semantic_map", evaluation / "maps" / "baseline")  # what `evaluate` leaves there
    save_config(
        load_config("lab", overrides={"particles": {"max_particles": 400, "min_particles": 100}}),
        evaluation / "config.yaml",
    )
    gif = write_demo_replay(viz_lab, evaluation, tmp_path / "replay-lab.gif", max_frames=6, width_px=400)
    with Image.open(gif) as image:
        assert image.n_frames == 6 and image.size[0] == 400
    with pytest.raises(ConfigError, match="config file not found"):
        write_demo_replay(viz_lab, tmp_path / "missing", tmp_path / "x.gif")
