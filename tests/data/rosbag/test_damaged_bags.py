"""A damaged bag (20 KB of garbage written into the middle of the file, made here) is never read silently: the loss is
counted against the bag's own index per topic, an error past 1 % lost, a warning and what could be read with
--allow-partial-bag."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from tests.data.rosbag.bags import Msgs, garbage_in_the_middle, tiny_map, turtlebot_items, write_bag
from vlmgloc.cli import main
from vlmgloc.data import Dataset
from vlmgloc.data.rosbag import import_bag
from vlmgloc.data.rosbag.options import BagImportOptions
from vlmgloc.data.rosbag.read import MessageTally, check_bag_complete, open_reader
from vlmgloc.errors import ImportDataError

pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin  # noqa: E402


def damaged_bag(tmp_path: Path, ros1: bool) -> Path:
    m = Msgs(ros1=ros1)
    items = turtlebot_items(m, seconds=6.0)
    if ros1:
        bag = write_bag(tmp_path / "tb.bag", m, items)
        garbage_in_the_middle(bag)
        return bag
    bag = write_bag(tmp_path / "tb", m, items, storage=StoragePlugin.MCAP)
    garbage_in_the_middle(next(bag.glob("*.mcap")))
    return bag


@pytest.mark.parametrize("ros1", [False, True], ids=["mcap", "ros1"])
def test_a_damaged_bag_is_refused_with_the_loss_per_topic_and_imported_in_part_when_allowed(tmp_path, ros1, caplog):
    bag = damaged_bag(tmp_path, ros1)
    map_yaml = tiny_map(tmp_path / "map.yaml")
    with pytest.raises(ImportDataError) as refused:
        import_bag([bag], map_yaml, tmp_path / "ds")
    text = str(refused.value)
    assert "the bag is damaged: read" in text and "--allow-partial-bag" in text
    assert "/camera/image_raw/compressed:" in text and "lost" in text
    assert not (tmp_path / "ds").exists()  # nothing written
    caplog.set_level(logging.WARNING)
    summary = import_bag([bag], map_yaml, tmp_path / "ds", options=BagImportOptions(allow_partial=True))
    assert 0 < summary.written < 60  # 6 s of 10 Hz camera, the frames after the damage are gone
    assert "the bag is damaged" in caplog.text and "going on with what was read" in caplog.text
    assert len(Dataset.open(tmp_path / "ds").mapping_sequences()[0].load()) == summary.written


def test_the_tally_counts_what_the_reader_gave_against_the_index(tmp_path):
    m = Msgs(ros1=False)
    bag = write_bag(tmp_path / "tb", m, turtlebot_items(m, seconds=2.0), storage=StoragePlugin.MCAP)
    reader = open_reader([bag], bag)
    try:
        tally = check_bag_complete(reader, reader.connections, bag, allow_partial=False)
    finally:
        reader.close()
    assert tally.lost() == {} and tally.error is None
    assert tally.read["/odom"] == tally.expected["/odom"] == 46
    partial = MessageTally({"/scan": 200, "/odom": 800}, error=None)
    partial.read.update({"/scan": 199, "/odom": 800})
    partial.check(bag, allow_partial=False)  # 1 of 1000 lost: under 1 %, a warning only
    partial.read["/odom"] = 780
    with pytest.raises(ImportDataError, match=r"/odom: 20 of 800 lost; /scan: 1 of 200 lost"):
        partial.check(bag, allow_partial=False)


def test_cli_import_bag_says_what_was_lost_and_takes_allow_partial_bag(tmp_path, capsys):
    bag = damaged_bag(tmp_path, ros1=False)
    args = ["import-bag", str(bag), "--map", str(tiny_map(tmp_path / "map.yaml")), "--out", str(tmp_path / "ds")]
    assert main(args) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "the bag is damaged" in err and "Traceback" not in err
    assert main([*args, "--allow-partial-bag"]) == 0
