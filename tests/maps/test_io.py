"""ROS map_server YAML + image loading with nav2 semantics, saving, the real maps, and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vlmgloc.errors import MapError
from vlmgloc.maps import OccupancyMap, load_map, save_map


def write_map(tmp_path: Path, pixels: np.ndarray, yaml_text: str, name="m.pgm", mode="L") -> Path:
    Image.fromarray(pixels, mode=mode).save(tmp_path / name)
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text)
    return path


BASE = "image: m.pgm\nresolution: 0.1\norigin: [1.0, -2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def test_trinary_semantics_and_row_flip(tmp_path):
    # image row 0 is the TOP of the map: the black pixel at the top-left is the cell with the highest y
    pixels = np.array([[0, 254, 205], [254, 254, 254]], dtype=np.uint8)
    m = load_map(write_map(tmp_path, pixels, BASE))
    assert m.grid.shape == (2, 3)
    np.testing.assert_array_equal(m.grid, [[0, 0, 0], [100, 0, -1]])
    assert m.origin == (1.0, -2.0, 0.0)
    assert m.is_occupied([[1.05, -1.85]])[0]  # col 0, row 1 (upper row)
    assert not m.is_occupied([[1.05, -1.95]])[0]


def test_negate_inverts(tmp_path):
    pixels = np.array([[0, 255]], dtype=np.uint8)
    m = load_map(write_map(tmp_path, pixels, BASE.replace("negate: 0", "negate: 1")))
    np.testing.assert_array_equal(m.grid, [[0, 100]])


def test_scale_mode_intermediate_values(tmp_path):
    # occ = 1 - shade; shade 128/255 -> occ 0.498 -> (0.498 - 0.196) / (0.65 - 0.196) * 100 = 66.5 -> 67
    pixels = np.array([[128, 0, 255]], dtype=np.uint8)
    m = load_map(write_map(tmp_path, pixels, BASE + "mode: scale\n"))
    occ = 1 - 128 / 255
    expected = int(np.rint((occ - 0.196) / (0.65 - 0.196) * 100))
    np.testing.assert_array_equal(m.grid, [[expected, 100, 0]])


def test_scale_mode_transparent_is_unknown(tmp_path):
    rgba = np.array([[[0, 0, 0, 255], [0, 0, 0, 0]]], dtype=np.uint8)
    m = load_map(write_map(tmp_path, rgba, BASE.replace("m.pgm", "m.png") + "mode: scale\n", name="m.png", mode="RGBA"))
    np.testing.assert_array_equal(m.grid, [[100, -1]])


def test_raw_mode_uses_pixel_values(tmp_path):
    pixels = np.array([[0, 42, 100, 200]], dtype=np.uint8)
    m = load_map(write_map(tmp_path, pixels, BASE + "mode: raw\n"))
    np.testing.assert_array_equal(m.grid, [[0, 42, 100, -1]])


def test_rgb_image_is_averaged(tmp_path):
    rgb = np.zeros((1, 2, 3), dtype=np.uint8)
    rgb[0, 1] = [254, 254, 254]
    m = load_map(write_map(tmp_path, rgb, BASE.replace("m.pgm", "m.png"), name="m.png", mode="RGB"))
    np.testing.assert_array_equal(m.grid, [[100, 0]])


def test_save_load_round_trip(tmp_path, rng):
    grid = rng.choice(np.array([0, 100, -1], dtype=np.int8), size=(37, 53))
    m = OccupancyMap.from_array(grid, 0.05, origin=(-1.5, 2.25, 0.0))
    for fmt in ("pgm", "png"):
        path = save_map(m, tmp_path / fmt / "map.yaml", image_format=fmt)
        back = load_map(path)
        np.testing.assert_array_equal(back.grid, m.grid)
        assert back.resolution == m.resolution and back.origin == m.origin
        assert back.content_hash == m.content_hash


@pytest.mark.parametrize(
    "name, shape, resolution, origin",
    [
        ("warehouse", (1674, 1006), 0.03, (-15.1, -25.0, 0.0)),
        ("depot", (307, 604), 0.05, (0.0, 0.0, 0.0)),
        ("tb3_sandbox", (384, 384), 0.05, (-10.0, -10.0, 0.0)),
    ],
)
def test_real_nav2_maps(real_maps_dir, name, shape, resolution, origin):
    m = load_map(real_maps_dir / f"{name}.yaml")
    assert m.grid.shape == shape and m.resolution == resolution and m.origin == origin
    assert set(np.unique(m.grid)).issubset({-1, 0, 100})
    assert m.occupied_mask.sum() > 500 and m.free_mask.sum() > 5000
    # the image's top row is the map's top: compare with the raw PGM read independently
    raw = np.asarray(Image.open(real_maps_dir / f"{name}.pgm").convert("L"))
    occ = 1.0 - raw / 255.0
    np.testing.assert_array_equal(m.occupied_mask, np.flipud(occ > 0.65))


def test_real_map_free_poses_raycast(real_maps_dir, rng):
    m = load_map(real_maps_dir / "depot.yaml")
    poses = m.sample_free(100, rng)
    r = m.raycast(poses, np.linspace(-np.pi, np.pi, 36, endpoint=False), 20.0)
    assert (r > 0).all() and (r <= 20.0).all() and (r < 20.0).mean() > 0.5


@pytest.mark.parametrize(
    "yaml_text, message",
    [
        ("- just\n- a list\n", "must be a mapping"),
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "missing required key 'image'"),
        ("image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "'resolution' must be a number"),
        ("image: m.pgm\nresolution: -0.1\norigin: [0, 0, 0]\n", "must be positive"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", "'origin' must be a list"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nfree_thresh: 0.7\noccupied_thresh: 0.6\n", "must be below"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\noccupied_thresh: 1.5\n", "must lie in [0, 1]"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nmode: fancy\n", "unsupported mode"),
        ("image: missing.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "not found"),
        ("image: m.pgm\nresolution: [0.1\n", "not valid YAML"),
    ],
)
def test_bad_yaml_errors_name_the_file(tmp_path, yaml_text, message):
    Image.fromarray(np.zeros((2, 2), np.uint8)).save(tmp_path / "m.pgm")
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(MapError) as info:
        load_map(path)
    assert message in str(info.value)
    assert "bad.yaml" in str(info.value)


def test_missing_yaml_and_unreadable_image(tmp_path):
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "nope.yaml")
    (tmp_path / "m.pgm").write_text("this is not an image")
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="cannot read map image"):
        load_map(tmp_path / "m.yaml")
