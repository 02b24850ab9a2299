"""Saving and loading a semantic map: round trip, refused mismatches, a save killed between its renames,
arrays of another map; meta.json's grid is covered by a checksum: an edited spacing (or origin, heading bins,
shape) is refused at load instead of moving every cell; a map saved before the checksum existed loads with
one warning."""

from __future__ import annotations

import json
import logging
import os
import stat

import numpy as np
import pytest

from tests.fixtures.semantic_maps import small_map
from vlmgloc.errors import SemanticMapError
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.semantic_map import SemanticMap


def test_save_load_round_trip(tmp_path):
    sm = small_map()
    sm.save(tmp_path / "m")
    back = SemanticMap.load(tmp_path / "m", encoder_fingerprint="hashing-384:v1")
    assert back.strings == sm.strings
    assert np.array_equal(back.string_index, sm.string_index)
    assert np.array_equal(back.string_embeddings, sm.string_embeddings)
    assert np.array_equal(back.class_vectors, sm.class_vectors)
    assert np.array_equal(back.grid.xy_index, sm.grid.xy_index)
    assert back.grid.origin == sm.grid.origin and back.grid.heading_bins == 4
    assert back.landmarks == sm.landmarks
    assert back.class_names == ["chair", "door"] and back.config == sm.config
    assert back.encoder_precision == "fp32"
    assert np.array_equal(back.poses, sm.poses)


def test_load_mismatch_errors(tmp_path):
    occ = OccupancyMap.from_array(np.zeros((10, 10), dtype=np.int8), 0.1)
    sm = small_map()
    sm.map_hash = occ.content_hash
    folder = sm.save(tmp_path / "m")
    SemanticMap.load(folder, occupancy_map=occ)
    with pytest.raises(SemanticMapError, match="encoder"):
        SemanticMap.load(folder, encoder_fingerprint="all-MiniLM-L6-v2")
    other = OccupancyMap.from_array(np.full((10, 10), 100, dtype=np.int8), 0.1)
    with pytest.raises(SemanticMapError, match="occupancy map"):
        SemanticMap.load(folder, occupancy_map=other)
    with pytest.raises(SemanticMapError, match="missing"):
        SemanticMap.load(tmp_path / "nothing")
    meta = json.loads((folder / "meta.json").read_text())
    meta["format_version"] = 99
    (folder / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SemanticMapError, match="format_version"):
        SemanticMap.load(folder)


def _other_map() -> SemanticMap:
    """The small map with different strings per cell (a map of another building, say)."""
    sm = small_map()
    return SemanticMap(
        grid=sm.grid,
        string_index=sm.string_index[::-1].copy(),
        strings=sm.strings,
        string_embeddings=sm.string_embeddings,
        class_names=sm.class_names,
        class_vectors=sm.class_vectors[::-1].copy(),
        landmarks=sm.landmarks,
        encoder_name=sm.encoder_name,
        encoder_fingerprint=sm.encoder_fingerprint,
        map_hash=sm.map_hash,
        config=sm.config,
    )


@pytest.mark.parametrize("killed_at", [1, 2])
def test_a_save_killed_between_its_renames_never_loads_as_a_valid_map(tmp_path, monkeypatch, killed_at):
    """Fault injection: the process dies at the first or second rename of a save over an older map."""
    folder = small_map().save(tmp_path / "m")
    real_replace = os.replace
    calls = {"n": 0}

    def dying_replace(src, dst):
        calls["n"] += 1
        if calls["n"] == killed_at:
            raise KeyboardInterrupt("killed")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", dying_replace)
    with pytest.raises(KeyboardInterrupt):
        _other_map().save(folder)
    monkeypatch.setattr(os, "replace", real_replace)
    if killed_at == 1:  # nothing renamed yet: the old map is intact
        assert np.array_equal(SemanticMap.load(folder).string_index, small_map().string_index)
    else:  # new arrays beside the old meta: refused, never a silently wrong map
        with pytest.raises(SemanticMapError, match="does not belong"):
            SemanticMap.load(folder)
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    _other_map().save(folder)
    assert np.array_equal(SemanticMap.load(folder).string_index, _other_map().string_index)


def test_arrays_copied_from_another_map_are_refused(tmp_path):
    first, second = small_map().save(tmp_path / "a"), _other_map().save(tmp_path / "b")
    (first / "arrays.npz").write_bytes((second / "arrays.npz").read_bytes())
    with pytest.raises(SemanticMapError, match="content hash"):
        SemanticMap.load(first)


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


def test_the_mapping_viewpoints_round_trip_and_a_map_without_them_loads(tmp_path):
    sm = small_map()
    assert SemanticMap.load(sm.save(tmp_path / "without")).mapping_viewpoints is None
    sm.mapping_viewpoints = np.array([[0.5, 0.25, 0.1], [1.0, 2.0, -3.0]])
    folder = sm.save(tmp_path / "with")
    back = SemanticMap.load(folder)
    assert back.mapping_viewpoints is not None and np.array_equal(back.mapping_viewpoints, sm.mapping_viewpoints)
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["mapping_viewpoints"] == {"version": 1, "frames": 2}
    meta["mapping_viewpoints"]["version"] = 99  # a layout this vlmgloc does not know: recomputed by update-map
    (folder / "meta.json").write_text(json.dumps(meta))
    assert SemanticMap.load(folder).mapping_viewpoints is None


@pytest.mark.parametrize("edit", ["none", "one cell's string", "one embedding value", "viewpoints", "corrupt parent"])
def test_a_parent_holding_exactly_the_arrays_is_copied_and_any_other_is_not(tmp_path, edit):
    """``save(reuse_arrays=...)`` (update-map's unchanged map): the parent's arrays.npz is copied byte for
    byte only when it holds exactly this map's arrays; one changed value, one array more, or an unreadable
    parent, and the arrays are written anew, so the saved map is always this one."""
    sm = small_map()
    parent = sm.save(tmp_path / "parent") / "arrays.npz"
    child = small_map()
    if edit == "one cell's string":
        child.string_index = child.string_index.copy()
        child.string_index[0] = (child.string_index[0] + 1) % len(child.strings)
    elif edit == "one embedding value":
        child.string_embeddings = child.string_embeddings.copy()
        child.string_embeddings[1, 0] += 1e-3
    elif edit == "viewpoints":
        child.mapping_viewpoints = np.zeros((2, 3))
    elif edit == "corrupt parent":
        parent.write_bytes(parent.read_bytes()[:100])
    folder = child.save(tmp_path / "child", reuse_arrays=parent)
    assert ((folder / "arrays.npz").read_bytes() == parent.read_bytes()) == (edit == "none")
    back = SemanticMap.load(folder)
    assert np.array_equal(back.string_index, child.string_index)
    assert np.array_equal(back.string_embeddings, child.string_embeddings)
    assert back.strings == child.strings and np.array_equal(back.class_vectors, child.class_vectors)
    assert (back.mapping_viewpoints is None) == (child.mapping_viewpoints is None)


def test_arrays_are_deflated_npy_members_and_a_map_saved_by_savez_compressed_still_loads(tmp_path):
    """arrays.npz is written at ARRAYS_COMPRESSLEVEL in numpy's own layout (one DEFLATE ``NAME.npy``
    member per array, read back by ``np.load``); a map whose arrays.npz ``np.savez_compressed`` wrote
    (zlib's default level, as vlmgloc saved maps before) loads the same."""
    import hashlib
    import zipfile

    sm = small_map()
    sm.mapping_viewpoints = np.array([[0.5, 0.5, 0.0], [1.0, 0.5, 1.5]])
    folder = sm.save(tmp_path / "m")
    with zipfile.ZipFile(folder / "arrays.npz") as archive:
        infos = archive.infolist()
    assert {info.filename for info in infos} == {
        f"{name}.npy"
        for name in (
            "xy_index",
            "string_index",
            "string_embeddings",
            "class_vectors",
            "strings_utf8",
            "string_offsets",
            "mapping_viewpoints",
        )
    }
    assert all(info.compress_type == zipfile.ZIP_DEFLATED for info in infos)
    with np.load(folder / "arrays.npz", allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    assert np.array_equal(arrays["string_embeddings"], sm.string_embeddings)
    assert arrays["string_index"].dtype == sm.string_index.dtype

    old = tmp_path / "old"
    old.mkdir()
    np.savez_compressed(old / "arrays.npz", **arrays)
    meta = json.loads((folder / "meta.json").read_text())
    meta["arrays_sha256"] = hashlib.sha256((old / "arrays.npz").read_bytes()).hexdigest()
    (old / "meta.json").write_text(json.dumps(meta))
    assert (old / "arrays.npz").read_bytes() != (folder / "arrays.npz").read_bytes()
    back, new = SemanticMap.load(old), SemanticMap.load(folder)
    assert back.strings == new.strings == sm.strings
    for name in ("string_index", "string_embeddings", "class_vectors", "mapping_viewpoints"):
        assert np.array_equal(getattr(back, name), getattr(new, name))
    assert np.array_equal(back.grid.xy_index, new.grid.xy_index)
