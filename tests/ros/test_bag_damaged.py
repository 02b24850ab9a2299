"""localize-bag on a damaged MCAP (20 KB of garbage mid-file, made here): refused before anything is written, with the
loss per topic; with --allow-partial-bag it localizes what could be read and says what was lost."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from tests.data.rosbag.bags import garbage_in_the_middle
from tests.ros.harness import write_input_bag
from vlmgloc.cli import main
from vlmgloc.data import Dataset

pytest.importorskip("rosbags")


def test_localize_bag_refuses_a_damaged_bag_unless_partial_bags_are_allowed(
    lab_with_images: Path,
    tmp_path,
    capsys,
    caplog,
):
    frames = Dataset.open(lab_with_images).sequence("test_00").load()
    bag = write_input_bag(tmp_path / "in", frames, "mcap")
    mcap = next(bag.glob("*.mcap"))
    garbage_in_the_middle(mcap, at=0.75)
    args = ["localize-bag", str(bag), "--dataset", str(lab_with_images), "--vlm", "none"]
    assert main([*args, "--out", str(tmp_path / "refused")]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "the bag is damaged: read" in err and "/scan:" in err and "--allow-partial-bag" in err
    assert not (tmp_path / "refused").exists()
    caplog.set_level(logging.WARNING)
    assert main([*args, "--out", str(tmp_path / "partial"), "--allow-partial-bag"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "the bag is damaged" in caplog.text and "going on with what was read" in caplog.text
    scans = int(err.split("localize-bag: ")[1].split(" scans")[0])
    assert 0 < scans < len(frames)
    assert (tmp_path / "partial" / "partial.mcap").is_file()
