"""Load and save ROS map_server maps (YAML + PGM/PNG) exactly as nav2_map_server reads them.

nav2 semantics (``nav2_map_server/src/map_io.cpp``): a pixel's shade is the mean of its colour
channels in [0, 1] (in ``trinary`` mode an alpha channel is averaged in as ``1 - alpha``);
``occ = shade`` if ``negate`` else ``1 - shade``. Then

* ``trinary``: ``occ > occupied_thresh`` -> 100, ``occ < free_thresh`` -> 0, else -1;
* ``scale``: a transparent pixel -> -1, else as trinary but values in between become
  ``rint(100 * (occ - free) / (occupied - free))``;
* ``raw``: the pixel value ``round(255 * shade)`` itself when in 0..100, else -1.

Image row 0 is the top of the map; the grid keeps row 0 at the bottom, so rows are flipped.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from vlmgloc.errors import MapError
from vlmgloc.files import read_mapping
from vlmgloc.maps.occupancy import OCCUPIED, UNKNOWN, OccupancyMap

__all__ = [
    "MapMetadata",
    "load_map",
    "load_map_metadata",
    "save_map",
    "MODES",
    "MAX_MAP_PIXELS",
    "RESOLUTION_RANGE_M",
    "MAX_ORIGIN_M",
]

MODES = ("trinary", "scale", "raw")
MAX_MAP_PIXELS = 100_000_000
"""Largest map image read (100 megapixels: 10 000 x 10 000 cells, a 500 m square at 5 cm; loading one
that size takes about 3 GB). The size is checked from the image header before any pixel is decoded,
so a small file that claims a huge size (a decompression bomb) is refused without allocating it."""
RESOLUTION_RANGE_M = (1e-4, 1e3)
"""Accepted ``resolution`` in metres per cell: 0.1 mm to 1 km (anything outside is a unit error)."""
MAX_ORIGIN_M = 1e7
"""Largest |x| or |y| of the map ``origin`` (10 000 km)."""


class MapMetadata(dict[str, Any]):
    """The parsed map YAML (image path resolved to an absolute path)."""


def _number(data: dict[str, Any], key: str, path: Path, default: float | None = None) -> float:
    if key not in data:
        if default is None:
            raise MapError(f"missing required key '{key}'", path=path)
        return default
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(str(value))
        except ValueError:
            raise MapError(f"'{key}' must be a number, got {data[key]!r}", path=path) from None
    value = float(value)
    if not np.isfinite(value):
        raise MapError(f"'{key}' must be finite, got {value}", path=path)
    return value


def load_map_metadata(yaml_path: str | Path) -> MapMetadata:
    """Parse and check a map YAML without reading the image."""
    path = Path(yaml_path)
    data = read_mapping(path, MapError, what="map YAML")
    if "image" not in data or not isinstance(data["image"], str) or not data["image"].strip():
        raise MapError("missing required key 'image' (the PGM/PNG file name)", path=path)
    resolution = _number(data, "resolution", path)
    if resolution <= 0:
        raise MapError(f"'resolution' must be positive, got {resolution}", path=path)
    low, high = RESOLUTION_RANGE_M
    if not low <= resolution <= high:
        raise MapError(
            f"'resolution' {resolution:g} m/cell is outside {low:g}..{high:g} m/cell (metres per cell, e.g. 0.05)",
            path=path,
        )
    origin = data.get("origin")
    if origin is None:
        raise MapError("missing required key 'origin' [x, y, yaw]", path=path)
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(f"'origin' must be a list [x, y, yaw], got {origin!r}", path=path)
    try:
        origin_values = [float(v) for v in origin]
    except (TypeError, ValueError):
        raise MapError(f"'origin' must hold three numbers, got {origin!r}", path=path) from None
    if not all(np.isfinite(origin_values)):
        raise MapError(f"'origin' must be finite, got {origin!r}", path=path)
    if max(abs(origin_values[0]), abs(origin_values[1])) > MAX_ORIGIN_M:
        raise MapError(f"'origin' {origin!r} is more than {MAX_ORIGIN_M:g} m from (0, 0)", path=path)
    occupied = _number(data, "occupied_thresh", path, 0.65)
    free = _number(data, "free_thresh", path, 0.196)
    if not (0.0 <= free <= 1.0 and 0.0 <= occupied <= 1.0):
        raise MapError(f"thresholds must lie in [0, 1]: free_thresh={free}, occupied_thresh={occupied}", path=path)
    if free >= occupied:
        raise MapError(f"free_thresh ({free}) must be below occupied_thresh ({occupied})", path=path)
    negate = data.get("negate", 0)
    if isinstance(negate, bool):
        negate = int(negate)
    if negate not in (0, 1):
        raise MapError(f"'negate' must be 0 or 1, got {negate!r}", path=path)
    mode = str(data.get("mode", "trinary")).strip().lower()
    if mode not in MODES:
        raise MapError(f"unsupported mode '{data.get('mode')}' (nav2 knows {', '.join(MODES)})", path=path)
    image = Path(data["image"])
    if not image.is_absolute():
        image = path.parent / image
    return MapMetadata(
        image=image,
        resolution=resolution,
        origin=tuple(origin_values),
        negate=int(negate),
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode,
    )


def _read_pixels(image_path: Path, yaml_path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Shade in [0, 1] (H, W) and alpha in [0, 1] or None; row 0 = top of the image."""
    if not image_path.is_file():
        raise MapError(f"map image '{image_path.name}' not found (looked in {image_path.parent})", path=yaml_path)
    try:
        with warnings.catch_warnings(), Image.open(image_path) as img:
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # our own limit applies below
            width, height = img.size
            if width * height > MAX_MAP_PIXELS:
                raise MapError(
                    f"map image '{image_path.name}' is {width} x {height} pixels, more than the "
                    f"{MAX_MAP_PIXELS:,} pixels accepted (maps.io.MAX_MAP_PIXELS)",
                    path=yaml_path,
                )
            img.load()
            mode = img.mode
            if mode in ("I", "I;16", "I;16B", "I;16L"):
                raw = np.asarray(img, dtype=np.float64)
                return raw / (65535.0 if raw.max() > 255 else 255.0), None
            alpha = None
            if mode in ("LA", "RGBA", "PA") or (mode == "P" and "transparency" in img.info):
                rgba = np.asarray(img.convert("RGBA"), dtype=np.float64) / 255.0
                alpha = rgba[..., 3]
                channels = rgba[..., :3] if mode != "LA" else rgba[..., :1]
            elif mode in ("L", "1"):
                channels = np.asarray(img.convert("L"), dtype=np.float64)[..., None] / 255.0
            else:
                channels = np.asarray(img.convert("RGB"), dtype=np.float64) / 255.0
    except Image.DecompressionBombError:  # PIL's own limit is above ours: this image is over ours too
        raise MapError(
            f"map image '{image_path.name}' is more than the {MAX_MAP_PIXELS:,} pixels accepted "
            "(maps.io.MAX_MAP_PIXELS)",
            path=yaml_path,
        ) from None
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise MapError(f"cannot read map image '{image_path.name}': {error}", path=yaml_path) from None
    return channels, alpha


def load_map(yaml_path: str | Path) -> OccupancyMap:
    """Load a ROS map_server map into an :class:`OccupancyMap`, with nav2's cell semantics."""
    path = Path(yaml_path)
    meta = load_map_metadata(path)
    channels, alpha = _read_pixels(meta["image"], path)
    mode = meta["mode"]
    if channels.ndim == 2:
        channels = channels[..., None]
    if mode == "trinary" and alpha is not None:
        channels = np.concatenate([channels, (1.0 - alpha)[..., None]], axis=-1)
    shade = channels.mean(axis=-1)
    occ = shade if meta["negate"] else 1.0 - shade
    occ_t, free_t = meta["occupied_thresh"], meta["free_thresh"]
    grid = np.full(shade.shape, UNKNOWN, dtype=np.int16)
    if mode == "raw":
        value = np.round(shade * 255.0)
        inside = (value >= 0) & (value <= 100)
        grid[inside] = value[inside]
    else:
        grid[occ > occ_t] = OCCUPIED
        grid[occ < free_t] = 0
        if mode == "scale":
            between = (occ >= free_t) & (occ <= occ_t)
            grid[between] = np.rint((occ[between] - free_t) / (occ_t - free_t) * 100.0)
            if alpha is not None:
                grid[alpha < 1.0] = UNKNOWN
    return OccupancyMap(np.flipud(grid).astype(np.int8), meta["resolution"], meta["origin"], source=str(path))


def save_map(occupancy: OccupancyMap, yaml_path: str | Path, image_format: str = "pgm") -> Path:
    """Write ``yaml_path`` and its image (map_saver's trinary convention: 254 free, 0 occupied, 205 unknown).

    The YAML uses mode trinary, negate 0, occupied_thresh 0.65 and free_thresh 0.196 (as ROS map_saver
    does, so pixel 205 stays unknown); loading it back gives the same grid (scale-mode values in
    between free and occupied are written as occupied or free by the 50 split of ``OccupancyMap``).
    """
    path = Path(yaml_path)
    if image_format not in ("pgm", "png"):
        raise MapError(f"unsupported image format '{image_format}' (pgm or png)", path=path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image_path = path.with_suffix(f".{image_format}")
    pixels = np.full(occupancy.grid.shape, 205, dtype=np.uint8)
    pixels[occupancy.free_mask] = 254
    pixels[occupancy.occupied_mask] = 0
    Image.fromarray(np.flipud(pixels), mode="L").save(image_path)
    meta = {
        "image": image_path.name,
        "mode": "trinary",
        "resolution": occupancy.resolution,
        "origin": [float(v) for v in occupancy.origin],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(meta, sort_keys=False))
    tmp.replace(path)
    return path
