"""Depth images and the robust depth of a detection box, shared by map building and annotation.

Depth values are what a depth camera measures: distance along the optical axis (z-depth), in metres.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import DatasetError

if TYPE_CHECKING:
    from PIL.Image import Image as PilImage

__all__ = ["load_depth_image", "box_depth", "open_image", "MILLIMETRES", "MAX_IMAGE_PIXELS"]

MILLIMETRES = 0.001
"""The usual scale of integer depth images (ROS 16UC1, RealSense, the bag importer's PNGs)."""
MAX_IMAGE_PIXELS = 50_000_000
"""Largest camera or depth image read (50 megapixels, ~8 200 x 6 100). Checked from the file header
before decoding, so a small file that claims a huge size (a decompression bomb) is refused."""


@contextmanager
def open_image(path: str | Path, max_pixels: int = MAX_IMAGE_PIXELS) -> Iterator[PilImage]:
    """``PIL.Image.open`` with the pixel limit checked before decoding; bad files raise :class:`DatasetError`."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # our own limit applies
            image = Image.open(path)
    except Image.DecompressionBombError:  # PIL's own limit is above ours: this image is over ours too
        raise DatasetError(
            f"image is more than the {max_pixels:,} pixels accepted (data.depth.MAX_IMAGE_PIXELS)", path=path
        ) from None
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise DatasetError(f"cannot read image: {error}", path=path) from None
    with image:
        width, height = image.size
        if width * height > max_pixels:
            raise DatasetError(
                f"image is {width} x {height} pixels, more than the {max_pixels:,} pixels accepted "
                "(data.depth.MAX_IMAGE_PIXELS)",
                path=path,
            )
        yield image


def load_depth_image(path: str | Path, depth_scale_m: float = MILLIMETRES) -> NDArray[np.float32]:
    """A depth image in metres, NaN where invalid (0, negative, NaN).

    Float images (32-bit TIFF/PNG mode F, float ``.npy``) are metres; integer images (16-bit PNG,
    integer ``.npy``) are units of ``depth_scale_m`` (millimetres by default). 8-bit images are
    rejected: they cannot hold a useful depth range.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError("depth image not found", path=path)
    try:
        if path.suffix.lower() == ".npy":
            mapped = np.load(path, allow_pickle=False, mmap_mode="r")
            if mapped.size > MAX_IMAGE_PIXELS:
                raise DatasetError(
                    f"depth array has {mapped.size:,} values, more than the {MAX_IMAGE_PIXELS:,} "
                    "accepted (data.depth.MAX_IMAGE_PIXELS)",
                    path=path,
                )
            raw = np.array(mapped)
        else:
            with open_image(path) as image:
                raw = np.asarray(image)
    except (OSError, ValueError) as error:
        raise DatasetError(f"cannot read depth image: {error}", path=path) from None
    if raw.ndim != 2:
        raise DatasetError(
            f"depth image must be single-channel 16-bit (units) or float (metres), got shape {raw.shape}", path=path
        )
    if np.issubdtype(raw.dtype, np.floating):
        depth = raw.astype(np.float32)
    elif np.issubdtype(raw.dtype, np.integer) and raw.dtype.itemsize >= 2:
        depth = (raw.astype(np.float64) * depth_scale_m).astype(np.float32)
    else:
        raise DatasetError(
            f"depth image must be 16-bit integer (units of {depth_scale_m} m) or float (metres), got {raw.dtype}",
            path=path,
        )
    depth[~np.isfinite(depth) | (depth <= 0.0)] = np.nan
    return depth


def box_depth(depth_image: NDArray[np.floating], box: Sequence[float]) -> float | None:
    """Median of the valid (finite, > 0) depths inside a ``[y1, x1, y2, x2]`` 0-1000 box; None if none."""
    height, width = depth_image.shape[:2]
    y1, x1, y2, x2 = (float(v) for v in box)
    r0 = int(np.clip(math.floor(min(y1, y2) / 1000.0 * height), 0, height - 1))
    r1 = int(np.clip(math.ceil(max(y1, y2) / 1000.0 * height), r0 + 1, height))
    c0 = int(np.clip(math.floor(min(x1, x2) / 1000.0 * width), 0, width - 1))
    c1 = int(np.clip(math.ceil(max(x1, x2) / 1000.0 * width), c0 + 1, width))
    patch = np.asarray(depth_image[r0:r1, c0:c1], dtype=np.float64)
    valid = patch[np.isfinite(patch) & (patch > 0.0)]
    return float(np.median(valid)) if valid.size else None
