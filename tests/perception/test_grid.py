"""The crop grid: tiles, labels, the ID -> box map, splitting into several grids."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vlmgloc.errors import VlmGlocError
from vlmgloc.perception.grid import compose_grids, crop_pixels, normalize_crop_id

COLOURS = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255)]


def shelf() -> tuple[Image.Image, list[tuple[float, float, float, float]]]:
    """A 500 x 200 white shelf with five coloured products of known boxes."""
    image = Image.new("RGB", (500, 200), (255, 255, 255))
    boxes = []
    for k, colour in enumerate(COLOURS):
        left, top, right, bottom = 20 + 95 * k, 40, 80 + 95 * k, 160
        image.paste(colour, (left, top, right, bottom))
        boxes.append((top / 200 * 1000, left / 500 * 1000, bottom / 200 * 1000, right / 500 * 1000))
    return image, boxes


def test_each_tile_shows_its_own_crop_and_label():
    image, boxes = shelf()
    (grid,) = compose_grids(image, boxes, tile_px=64, pad=0.0)
    assert grid.n == 5 and [c.id for c in grid.cells] == ["C0", "C1", "C2", "C3", "C4"]
    assert grid.image.size == (3 * 64 + 2 * 6, 2 * (64 + 14) + 6)
    pixels = np.asarray(grid.image)
    for cell, colour in zip(grid.cells, COLOURS):
        x0, y0, x1, y1 = cell.tile
        centre = pixels[(y0 + 14 + y1) // 2, (x0 + x1) // 2]
        assert tuple(centre) == colour
        band = pixels[y0 : y0 + 14, x0:x1]
        assert (band == 0).all(axis=2).mean() > 0.5, "label band is black"
        assert band.max() > 200, "white ID text drawn in the band"
    assert grid.boxes_by_id()["C3"] == boxes[3]


def test_split_into_grids_each_labelled_from_c0():
    image, boxes = shelf()
    grids = compose_grids(image, boxes, tile_px=32, max_per_grid=2)
    assert [g.n for g in grids] == [2, 2, 1]
    assert [c.id for g in grids for c in g.cells] == ["C0", "C1", "C0", "C1", "C0"]
    assert [c.index for g in grids for c in g.cells] == [0, 1, 2, 3, 4]
    assert grids[2].boxes_by_id() == {"C0": boxes[4]}
    assert compose_grids(image, [], tile_px=32) == []


def test_crop_pixels_pads_and_clips():
    assert crop_pixels((0, 0, 500, 500), 100, 100, pad=0.1) == (0, 0, 55, 55)
    assert crop_pixels((400, 400, 600, 600), 100, 100, pad=0.0) == (40, 40, 60, 60)
    left, top, right, bottom = crop_pixels((500, 500, 500, 500), 100, 100, pad=0.0)
    assert right - left >= 1 and bottom - top >= 1


def test_aspect_ratio_is_kept():
    image = Image.new("RGB", (400, 100), (0, 0, 0))
    image.paste((255, 0, 0), (0, 0, 400, 100))
    (grid,) = compose_grids(image, [(0, 0, 1000, 1000)], tile_px=80, pad=0.0)
    red = (np.asarray(grid.image)[..., 0] == 255) & (np.asarray(grid.image)[..., 1] == 0)
    rows = np.where(red.any(axis=1))[0]
    assert 18 <= len(rows) <= 22, "a 4:1 crop fitted to 80 px is 20 px tall"


@pytest.mark.parametrize(
    "raw, expected",
    [
        ("C12", "C12"),
        ("c12", "C12"),
        (" C 3 ", "C3"),
        ("[C-7]", "C7"),
        ("5", "C5"),
        ("C05", "C5"),
        ("#2", "C2"),
        ("X1", "X1"),
    ],
)
def test_normalize_crop_id(raw, expected):
    assert normalize_crop_id(raw) == expected


def test_bad_layout_is_an_error():
    image, boxes = shelf()
    with pytest.raises(VlmGlocError):
        compose_grids(image, boxes, tile_px=4)
    with pytest.raises(VlmGlocError):
        compose_grids(image, boxes, max_per_grid=0)
