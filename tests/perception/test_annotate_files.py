"""annotate changes only what it owns: frames.jsonl keeps its mode and owner (even when every frame failed), a
symlinked frames.jsonl is written through (the link stays), every frame it could not read is reported, and an
answer with thousands of objects is stored capped and counted."""

from __future__ import annotations

import json
import logging
import os
import stat
from pathlib import Path

import pytest

from tests.perception.vlm.fake_servers import Reply, ScriptedServer, gemini_body
from tests.perception.walk import LAB_ANSWER, N_FRAMES, client_for, frames_of, make_dataset
from vlmgloc.cli import main
from vlmgloc.data import Dataset, write_frames
from vlmgloc.perception.annotate import AnnotateOptions, annotate_sequence


def frames_path(root: Path) -> Path:
    return root / "sequences" / "walk" / "frames.jsonl"


def mode_of(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mode", [0o664, 0o640, 0o444 | 0o200])
def test_frames_keep_their_mode_when_annotated_and_when_every_frame_failed(tmp_path, gemini_key, dead_url, mode):
    root = make_dataset(tmp_path / "ds")
    os.chmod(frames_path(root), mode)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    assert mode_of(frames_path(root)) == mode and frames_of(root)[0]["vlm"]["status"] == "ok"
    failed = annotate_sequence(Dataset.open(root), "walk", client=client_for(dead_url, tmp_path / "d.sqlite", 1))
    assert failed.failed == N_FRAMES and mode_of(frames_path(root)) == mode


@pytest.mark.skipif(os.geteuid() != 0, reason="only root may give a file to another user")
def test_frames_keep_their_owner_and_group(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    os.chown(frames_path(root), 12345, 23456)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    info = frames_path(root).stat()
    assert (info.st_uid, info.st_gid) == (12345, 23456)


def test_a_symlinked_frames_file_is_written_through_and_the_link_stays(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    shared = tmp_path / "shared" / "walk-frames.jsonl"
    shared.parent.mkdir()
    frames_path(root).rename(shared)
    os.chmod(shared, 0o664)
    frames_path(root).symlink_to(shared)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        report = annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    assert frames_path(root).is_symlink() and frames_path(root).resolve() == shared.resolve()
    assert report.written == shared.resolve() and mode_of(shared) == 0o664
    assert all(len(f["annotation"]["objects"]) == 2 for f in frames_of(root))
    assert not list(shared.parent.glob(".*.tmp")) and not list(frames_path(root).parent.glob(".*.tmp"))
    assert write_frames(frames_path(root), [json.loads(line) for line in shared.read_text().splitlines()[:2]]) == 2
    assert frames_path(root).is_symlink() and len(shared.read_text().splitlines()) == 2  # the dataset writer too


def test_a_frame_whose_image_leaves_the_dataset_is_reported_not_dropped_silently(tmp_path, gemini_key, caplog):
    root = make_dataset(tmp_path / "ds")
    outside = tmp_path / "elsewhere.png"
    image = root / "sequences" / "walk" / "images" / "0002.png"
    outside.write_bytes(image.read_bytes())
    image.unlink()
    image.symlink_to(outside)
    caplog.set_level(logging.WARNING)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        report = annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
        assert server.hits == N_FRAMES - 1
    assert report.unreadable == 2  # the symlinked image, and the broken last line
    assert report.ok == N_FRAMES - 1
    messages = [r.getMessage() for r in caplog.records]
    assert any("frames.jsonl:3: frame not annotated" in m and "leaves the dataset folder" in m for m in messages)
    assert any("frames.jsonl:7: frame not annotated" in m and "malformed JSON" in m for m in messages)
    assert "annotation" not in frames_of(root)[2]  # left as it was


def test_cli_summary_counts_unreadable_frames_and_capped_answers(tmp_path, gemini_key, capsys):
    root = make_dataset(tmp_path / "ds")
    huge = json.dumps(
        [{"box": [0, 0, 100, 100], "label": f"chair {i}", "perm": "QS", "conf": 0.9} for i in range(5000)]
    )
    with ScriptedServer([Reply(200, gemini_body(huge))]) as server:
        code = main(["annotate", str(root), "--backend", "gemini", "--base-url", server.url, "--max-objects", "300"])
    assert code == 0
    err = " ".join(capsys.readouterr().err.split())
    assert f"{N_FRAMES} answers had more than 300 objects" in err
    assert "1 frame lines could not be read and were not annotated" in err
    stored = frames_of(root)
    assert all(len(f["annotation"]["objects"]) == 300 and f["vlm"]["capped"] == 4700 for f in stored)


def test_answers_are_capped_at_the_configured_default(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    huge = json.dumps([{"label": f"poster {i}", "perm": "S", "conf": 0.9} for i in range(1000)])
    with ScriptedServer([Reply(200, gemini_body(huge))]) as server:
        report = annotate_sequence(
            Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"), options=AnnotateOptions()
        )
    assert report.capped == N_FRAMES
    assert {len(f["annotation"]["objects"]) for f in frames_of(root)} == {200}
