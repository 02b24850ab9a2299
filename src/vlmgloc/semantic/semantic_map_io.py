"""Save and load a :class:`SemanticMap`: ``arrays.npz`` (no pickles) and ``meta.json`` in one folder.

``meta.json`` records the SHA-256 of the ``arrays.npz`` it belongs to and of its grid block, and
loading checks both, so an interrupted save or a hand-edited grid is refused instead of loading as a
valid but wrong map. ``SemanticMap.save`` / ``SemanticMap.load`` call these.
"""

from __future__ import annotations

import json
import logging
import zipfile
import zlib
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import SemanticMapError
from vlmgloc.files import read_mapping
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.semantic.pose_grid import PoseGrid
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.semantic.visibility import CameraVisibility

__all__ = [
    "write_semantic_map",
    "read_semantic_map",
    "pack_strings",
    "unpack_strings",
    "FORMAT_VERSION",
    "ARRAYS_FILE",
    "META_FILE",
]

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
VIEWPOINTS_VERSION = 1
"""The layout of ``meta.json``'s ``mapping_viewpoints`` record (an array ``mapping_viewpoints`` in the npz)."""
ARRAYS_FILE = "arrays.npz"
META_FILE = "meta.json"
ARRAYS_COMPRESSLEVEL = 1
"""DEFLATE level of the members of ``arrays.npz``: level 1 compresses a store's map about 2.5 times as fast as
numpy's ``savez_compressed`` (zlib's default, 6) into a third more bytes; ``np.load`` reads any level."""


def pack_strings(strings: list[str]) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Strings as one UTF-8 byte array + offsets, so ``.npz`` files hold text without pickles."""
    encoded = [s.encode("utf-8") for s in strings]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(b) for b in encoded])
    return np.frombuffer(b"".join(encoded), dtype=np.uint8).copy(), offsets


def unpack_strings(data: NDArray[np.uint8], offsets: NDArray[np.int64]) -> list[str]:
    """The inverse of :func:`pack_strings`."""
    raw = data.tobytes()
    return [raw[offsets[i] : offsets[i + 1]].decode("utf-8") for i in range(len(offsets) - 1)]


def _holds_exactly(path: Path, arrays: dict[str, NDArray[Any]]) -> bool:
    """Whether the ``.npz`` at ``path`` holds exactly ``arrays`` (the members numpy would write for them:
    same names, and each member's size and CRC-32, which the zip directory records, those of the array's
    ``.npy`` bytes); False when it cannot be read."""
    import io

    try:
        with zipfile.ZipFile(path) as archive:
            members = {info.filename: info for info in archive.infolist()}
    except (OSError, zipfile.BadZipFile):
        return False
    if set(members) != {f"{name}.npy" for name in arrays}:
        return False
    for name, array in sorted(arrays.items(), key=lambda kv: kv[1].nbytes):
        info = members[f"{name}.npy"]
        if not array.nbytes <= info.file_size <= array.nbytes + 65536:  # the .npy header is a few dozen bytes
            return False
        buffer = io.BytesIO()
        np.lib.format.write_array(buffer, np.asanyarray(array), allow_pickle=False)
        data = buffer.getbuffer()
        if len(data) != info.file_size or zlib.crc32(data) != info.CRC:
            return False
    return True


def _write_npz(out: BinaryIO, arrays: dict[str, NDArray[Any]]) -> None:
    """``arrays`` as an ``.npz`` (``np.savez_compressed``'s layout: one ``NAME.npy`` member per array,
    DEFLATE, zip64 headers, no pickles) at :data:`ARRAYS_COMPRESSLEVEL`."""
    with zipfile.ZipFile(
        out, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=ARRAYS_COMPRESSLEVEL, allowZip64=True
    ) as archive:
        for name, array in arrays.items():
            with archive.open(f"{name}.npy", mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)


def write_semantic_map(semantic_map: SemanticMap, folder: str | Path, reuse_arrays: Path | None = None) -> Path:
    """Write ``arrays.npz`` (no pickles) and ``meta.json`` into ``folder`` as one unit; returns the folder.

    ``meta.json`` records the SHA-256 of the ``arrays.npz`` it belongs to, and :func:`read_semantic_map`
    checks it: a save killed between the two renames (new arrays, old meta) is refused at load
    instead of loading as a valid but wrong map. Both files are written completely under unique
    temporary names before either is renamed into place. ``reuse_arrays`` is another map's
    ``arrays.npz`` (``update-map``'s parent): when it holds exactly this map's arrays it is copied
    instead of compressed again.
    """
    import hashlib
    import os
    import shutil
    import tempfile

    from vlmgloc.jsonio import atomic_write_text, dumps_json, replace_keeping_attributes

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data, offsets = pack_strings(semantic_map.strings)
    viewpoints = semantic_map.mapping_viewpoints
    arrays: dict[str, Any] = {
        "xy_index": semantic_map.grid.xy_index,
        "string_index": semantic_map.string_index,
        "string_embeddings": semantic_map.string_embeddings,
        "class_vectors": semantic_map.class_vectors,
        "strings_utf8": data,
        "string_offsets": offsets,
    }
    if viewpoints is not None:
        arrays["mapping_viewpoints"] = viewpoints
    handle, tmp_name = tempfile.mkstemp(dir=folder, prefix="." + ARRAYS_FILE + ".", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(handle, "wb") as out:
            if reuse_arrays is not None and _holds_exactly(reuse_arrays, arrays):
                with open(reuse_arrays, "rb") as source:
                    shutil.copyfileobj(source, out)
            else:
                _write_npz(out, arrays)
            out.flush()
            os.fsync(out.fileno())
        digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
        grid = json.loads(
            dumps_json(
                {
                    "origin": list(semantic_map.grid.origin),
                    "spacing": semantic_map.grid.spacing,
                    "heading_bins": semantic_map.grid.heading_bins,
                    "shape": list(semantic_map.grid.shape),
                }
            )
        )
        meta = {
            "format_version": FORMAT_VERSION,
            "arrays_sha256": digest,
            "grid_sha256": _grid_digest(grid),
            "grid": grid,
            "n_cells": semantic_map.n_cells,
            "n_strings": len(semantic_map.strings),
            "dim": semantic_map.dim,
            "class_names": semantic_map.class_names,
            "encoder": {
                "name": semantic_map.encoder_name,
                "fingerprint": semantic_map.encoder_fingerprint,
                "precision": semantic_map.encoder_precision,
            },
            "map_hash": semantic_map.map_hash,
            "config": semantic_map.config,
            "visibility": None if semantic_map.visibility is None else semantic_map.visibility.to_dict(),
            "landmarks": [lm.to_dict() for lm in semantic_map.landmarks],
            "lineage": list(semantic_map.lineage),
        }
        if viewpoints is not None:
            meta["mapping_viewpoints"] = {"version": VIEWPOINTS_VERSION, "frames": int(viewpoints.shape[0])}
        meta_text = dumps_json(meta, indent=1)
        replace_keeping_attributes(tmp, folder / ARRAYS_FILE)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    atomic_write_text(folder / META_FILE, meta_text)
    return folder


def read_semantic_map(
    folder: str | Path, occupancy_map: OccupancyMap | None = None, encoder_fingerprint: str | None = None
) -> SemanticMap:
    """Read a saved map; with ``occupancy_map`` / ``encoder_fingerprint`` given, refuse a mismatch."""
    folder = Path(folder)
    meta_path, arrays_path = folder / META_FILE, folder / ARRAYS_FILE
    for path in (meta_path, arrays_path):
        if not path.is_file():
            dataset = folder.parent if (folder.parent / "dataset.yaml").is_file() else "DATASET"
            raise SemanticMapError(
                f"no semantic map here ({path.name} is missing): build one with `vlmgloc build-map {dataset}`",
                path=folder,
            )
    meta = read_mapping(meta_path, SemanticMapError, what=META_FILE)
    if meta.get("format_version") != FORMAT_VERSION:
        raise SemanticMapError(
            f"unsupported semantic map format_version {meta.get('format_version')!r}"
            f" (this vlmgloc reads {FORMAT_VERSION})",
            path=meta_path,
        )
    fingerprint = str(meta.get("encoder", {}).get("fingerprint", ""))
    if encoder_fingerprint is not None and encoder_fingerprint != fingerprint:
        raise SemanticMapError(
            f"semantic map was built with encoder '{fingerprint}', but the encoder in use is "
            f"'{encoder_fingerprint}': rebuild the map (vlmgloc build-map) with this encoder",
            path=folder,
        )
    map_hash = meta.get("map_hash")
    if occupancy_map is not None and map_hash != occupancy_map.content_hash:
        raise SemanticMapError(
            f"semantic map was built for occupancy map {map_hash}, but this occupancy map is "
            f"{occupancy_map.content_hash}"
            + (f" ({occupancy_map.source})" if occupancy_map.source else "")
            + ": rebuild the map (vlmgloc build-map)",
            path=folder,
        )
    expected = meta.get("arrays_sha256")
    if expected is not None:
        import hashlib

        try:
            actual = hashlib.sha256(arrays_path.read_bytes()).hexdigest()
        except OSError as error:
            raise SemanticMapError(f"cannot read {ARRAYS_FILE}: {error}", path=folder) from None
        if actual != expected:
            raise SemanticMapError(
                f"{ARRAYS_FILE} does not belong to {META_FILE} (content hash differs: an interrupted save or a "
                "file copied from another map): rebuild the map (vlmgloc build-map)",
                path=folder,
            )
    _check_grid_digest(meta, folder)
    try:
        with np.load(arrays_path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
        grid_meta = meta["grid"]
        grid = PoseGrid(tuple(grid_meta["origin"]), grid_meta["spacing"], grid_meta["heading_bins"], arrays["xy_index"])
        strings = unpack_strings(arrays["strings_utf8"], arrays["string_offsets"])
        landmarks = [Landmark.from_dict(d) for d in meta.get("landmarks", [])]
        views = meta.get("mapping_viewpoints")
        viewpoints = (
            arrays["mapping_viewpoints"]
            if isinstance(views, dict) and views.get("version") == VIEWPOINTS_VERSION
            else None  # saved without them, or in a layout this vlmgloc does not know: update-map recomputes them
        )
        return SemanticMap(
            grid=grid,
            string_index=arrays["string_index"],
            strings=strings,
            string_embeddings=arrays["string_embeddings"],
            class_names=list(meta.get("class_names", [])),
            class_vectors=arrays["class_vectors"],
            landmarks=landmarks,
            encoder_name=str(meta.get("encoder", {}).get("name", "")),
            encoder_fingerprint=fingerprint,
            encoder_precision=str(meta.get("encoder", {}).get("precision", "")),
            map_hash=map_hash,
            config=dict(meta.get("config", {})),
            visibility=CameraVisibility.from_dict(meta["visibility"]) if meta.get("visibility") else None,
            lineage=[dict(entry) for entry in meta.get("lineage", [])],
            mapping_viewpoints=viewpoints,
        )
    except SemanticMapError as error:
        raise SemanticMapError(error.message, path=folder) from None
    except (KeyError, ValueError, TypeError, OSError, UnicodeDecodeError, zipfile.BadZipFile) as error:
        raise SemanticMapError(f"corrupt semantic map: {type(error).__name__}: {error}", path=folder) from None


def _grid_digest(grid: Any) -> str:
    """SHA-256 of the grid block of ``meta.json`` (canonical JSON: sorted keys, no spaces)."""
    import hashlib

    return hashlib.sha256(json.dumps(grid, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


_unchecked_grids: set[str] = set()


def _check_grid_digest(meta: dict[str, Any], folder: Path) -> None:
    """Refuse a ``meta.json`` whose grid (origin, spacing, heading bins, shape) is not the one it was saved
    with: the arrays are indexed by that grid, so an edited spacing would load and move every cell.
    A map saved before ``grid_sha256`` existed loads with one warning per folder."""
    expected = meta.get("grid_sha256")
    if expected is None:
        key = str(folder.resolve())
        if key not in _unchecked_grids:
            _unchecked_grids.add(key)
            log.warning(
                "%s: this semantic map has no grid checksum (saved by an older vlmgloc): rebuild it with "
                "build-map to have its grid checked",
                folder,
            )
        return
    if _grid_digest(meta.get("grid")) != expected:
        raise SemanticMapError(
            f"{META_FILE}'s grid (origin, spacing, heading bins, shape) is not the one the map was saved with "
            "(edited by hand?); its cells would be misplaced: rebuild the map (vlmgloc build-map)",
            path=folder,
        )
