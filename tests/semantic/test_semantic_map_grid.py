"""meta.json's grid is covered by a checksum: an edited spacing (or origin, heading bins, shape) is refused at load
instead of moving every cell; a map saved before the checksum existed loads with one warning."""

from __future__ import annotations

import json
import logging
import os
import stat

import pytest

from tests.fixtures.semantic_maps import small_map
from vlmgloc.errors import SemanticMapError
from vlmgloc.semantic.semantic_map import SemanticMap


@pytest.mark.parametrize(
    "edit",
    [
        lambda g: g.update(spacing=0.25),
        lambda g: g.update(origin=[1.0, 2.5]),
        lambda g: g.update(heading_bins=8),
        lambda g: g.update(spacing=0.5000001),
    ],
)
def test_an_edited_grid_is_refused(tmp_path, edit):
    folder = small_map().save(tmp_path / "m")
    meta = json.loads((folder / "meta.json").read_text())
    edit(meta["grid"])
    (folder / "meta.json").write_text(json.dumps(meta, indent=1))
    with pytest.raises(SemanticMapError, match="grid .* is not the one the map was saved with"):
        SemanticMap.load(folder)


def test_an_unedited_grid_loads_however_meta_json_is_formatted(tmp_path):
    folder = small_map().save(tmp_path / "m")
    meta = json.loads((folder / "meta.json").read_text())
    (folder / "meta.json").write_text(json.dumps(meta, indent=4, sort_keys=True))
    assert SemanticMap.load(folder).grid.spacing == 0.5


def test_a_map_without_the_checksum_loads_with_one_warning(tmp_path, caplog):
    folder = small_map().save(tmp_path / "old")
    meta = json.loads((folder / "meta.json").read_text())
    del meta["grid_sha256"]
    (folder / "meta.json").write_text(json.dumps(meta))
    caplog.set_level(logging.WARNING)
    for _ in range(3):
        SemanticMap.load(folder)
    assert sum("no grid checksum" in r.getMessage() for r in caplog.records) == 1


def test_a_resaved_map_keeps_its_files_modes(tmp_path):
    folder = small_map().save(tmp_path / "m")
    for name in ("meta.json", "arrays.npz"):
        os.chmod(folder / name, 0o644)
    small_map().save(folder)
    assert {stat.S_IMODE((folder / n).stat().st_mode) for n in ("meta.json", "arrays.npz")} == {0o644}
