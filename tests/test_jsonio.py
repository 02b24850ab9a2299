"""Atomic writes: a clean exit replaces the file (mode kept, through a link), an error leaves it as it was."""

import os
import stat

import numpy as np
import pytest

from vlmgloc.jsonio import atomic_file, atomic_write_text, write_json


def test_an_error_while_writing_leaves_the_old_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "arrays.npz"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_file(path) as out:
        out.write(b"half of the new")
        raise RuntimeError("the writer failed")
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz"]


def test_a_clean_exit_replaces_the_file_keeping_its_mode(tmp_path):
    path = tmp_path / "arrays.npz"
    path.write_bytes(b"old")
    path.chmod(0o640)
    with atomic_file(path) as out:
        np.savez(out, x=np.arange(3))
    assert np.array_equal(np.load(path)["x"], [0, 1, 2])
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_text_and_json_go_through_a_link_to_its_target(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("{}")
    link = tmp_path / "link.json"
    os.symlink(target, link)
    assert atomic_write_text(link, "x") == target
    assert link.is_symlink() and target.read_text() == "x"
    write_json(link, {"a": float("nan")})
    assert target.read_text().strip().replace(" ", "").replace("\n", "") == '{"a":null}'
