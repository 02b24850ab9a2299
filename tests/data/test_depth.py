"""Depth images: the median valid depth in a box, the accepted image formats."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vlmgloc.data.depth import box_depth, load_depth_image
from vlmgloc.errors import DatasetError


def test_box_depth_median_of_valid_pixels():
    depth = np.full((100, 200), np.nan, dtype=np.float32)
    depth[40:60, 50:100] = 2.0
    depth[40:45, 50:100] = 3.0
    depth[50, 60] = 0.0
    # box rows 40-60 (y 400-600 of 1000), cols 50-100 (x 250-500)
    assert box_depth(depth, [400, 250, 600, 500]) == pytest.approx(2.0)
    assert box_depth(depth, [0, 0, 100, 100]) is None


def test_load_depth_image_formats(tmp_path):
    mm = np.array([[0, 1500], [2500, 65535]], dtype=np.uint16)
    Image.fromarray(mm).save(tmp_path / "d.png")
    depth = load_depth_image(tmp_path / "d.png")
    assert np.isnan(depth[0, 0]) and depth[0, 1] == pytest.approx(1.5) and depth[1, 0] == pytest.approx(2.5)
    np.save(tmp_path / "d.npy", np.array([[1.25, -1.0]], dtype=np.float32))
    depth = load_depth_image(tmp_path / "d.npy")
    assert depth[0, 0] == pytest.approx(1.25) and np.isnan(depth[0, 1])
    Image.fromarray(np.zeros((2, 2, 3), dtype=np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(DatasetError, match="16-bit"):
        load_depth_image(tmp_path / "rgb.png")
    with pytest.raises(DatasetError, match="not found"):
        load_depth_image(tmp_path / "missing.png")
