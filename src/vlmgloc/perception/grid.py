"""The grocery front end's crop grid: detector boxes cut from a shelf image, tiled and labelled C0, C1, ...

The paper sends the VLM one image holding all product crops of a frame, each labelled with an ID,
and asks for one answer per ID. :func:`compose_grids` builds that image (several when a frame has
more crops than fit one grid) and keeps the ID -> box map, so each
product the VLM names goes back to its box, hence to a bearing and a depth. Each grid is labelled
from C0, exactly as the prompt describes it; a cell's ``index`` is the box's place in the frame.

Layout choices the paper leaves open (documented in ``docs/vlm.md``): each box is enlarged by
``pad`` of its size on every side (context helps reading a label), resized to fit a square tile
keeping its aspect ratio, centred on a grey tile below a black label band with the white ID, cells parted by white gaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from vlmgloc.errors import VlmGlocError

if TYPE_CHECKING:
    from PIL import Image, ImageFont

__all__ = ["GridCell", "CropGrid", "compose_grids", "crop_pixels", "normalize_crop_id"]

Box = tuple[float, float, float, float]

_BACKGROUND = (128, 128, 128)
_BAND = (0, 0, 0)
_TEXT = (255, 255, 255)
_GAP = (255, 255, 255)


@dataclass(frozen=True)
class GridCell:
    """One tile: its label in this grid, the source box (0-1000 ``[y1, x1, y2, x2]``), where it sits
    in the grid image (pixels) and the box's index in the frame's box list."""

    id: str
    box: Box
    tile: tuple[int, int, int, int]
    index: int


@dataclass(frozen=True)
class CropGrid:
    """A grid image and its cells, in ID order."""

    image: Image.Image
    cells: tuple[GridCell, ...]

    @property
    def n(self) -> int:
        return len(self.cells)

    def boxes_by_id(self) -> dict[str, Box]:
        return {cell.id: cell.box for cell in self.cells}

    def cells_by_id(self) -> dict[str, GridCell]:
        return {cell.id: cell for cell in self.cells}


def normalize_crop_id(value: str, prefix: str = "C") -> str:
    """``"C12"`` for ``"c12"``, ``"C 12"``, ``"C-12"``, ``"12"`` or ``"[C12]"``; other text comes back upper-cased."""
    text = "".join(ch for ch in str(value).strip().upper() if ch.isalnum())
    if text.isdigit():
        return f"{prefix.upper()}{int(text)}"
    if text.startswith(prefix.upper()) and text[len(prefix) :].isdigit():
        return f"{prefix.upper()}{int(text[len(prefix) :])}"
    return text


def crop_pixels(box: Box, width: int, height: int, pad: float) -> tuple[int, int, int, int]:
    """Pixel rectangle ``(left, top, right, bottom)`` of a 0-1000 box enlarged by ``pad`` of its size, clipped."""
    y1, x1, y2, x2 = box
    left, right = x1 / 1000.0 * width, x2 / 1000.0 * width
    top, bottom = y1 / 1000.0 * height, y2 / 1000.0 * height
    grow_x, grow_y = pad * (right - left), pad * (bottom - top)
    left_px = int(math.floor(max(0.0, left - grow_x)))
    top_px = int(math.floor(max(0.0, top - grow_y)))
    right_px = int(math.ceil(min(float(width), right + grow_x)))
    bottom_px = int(math.ceil(min(float(height), bottom + grow_y)))
    return left_px, top_px, max(right_px, left_px + 1), max(bottom_px, top_px + 1)


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):
        return ImageFont.load_default()


def compose_grids(
    image: Image.Image,
    boxes: list[Box],
    tile_px: int = 224,
    max_per_grid: int = 48,
    pad: float = 0.05,
    columns: int | None = None,
    prefix: str = "C",
    gap_px: int = 6,
) -> list[CropGrid]:
    """Crop every box from ``image`` and tile the crops into labelled grids of at most ``max_per_grid``.

    Args:
        image: the full frame.
        boxes: 0-1000 ``[y1, x1, y2, x2]`` boxes, in the order their IDs are given.
        tile_px: side of the square area each crop is fitted into.
        max_per_grid: crops per grid image (more crops give further grids).
        pad: box enlargement on every side, as a fraction of the box size.
        columns: tiles per row (default: ``ceil(sqrt(n))``).
        prefix: ID prefix (``C`` as in the paper's prompt).
        gap_px: white space between cells, so no crop seems to belong to a neighbour's label.

    Returns:
        One :class:`CropGrid` per ``max_per_grid`` boxes (none for no boxes), each labelled from C0.
    """
    from PIL import Image, ImageDraw

    if tile_px < 16:
        raise VlmGlocError(f"grid tile size must be at least 16 px, got {tile_px}")
    if gap_px < 0:
        raise VlmGlocError(f"grid gap must not be negative, got {gap_px}")
    if max_per_grid < 1:
        raise VlmGlocError(f"max crops per grid must be at least 1, got {max_per_grid}")
    source = image.convert("RGB")
    width, height = source.size
    band = max(14, tile_px // 8)
    font = _font(int(band * 0.8))
    grids: list[CropGrid] = []
    for start in range(0, len(boxes), max_per_grid):
        chunk = boxes[start : start + max_per_grid]
        n = len(chunk)
        cols = columns or int(math.ceil(math.sqrt(n)))
        cols = max(1, min(cols, n))
        rows = int(math.ceil(n / cols))
        cell_w, cell_h = tile_px, tile_px + band
        step_x, step_y = cell_w + gap_px, cell_h + gap_px
        canvas = Image.new("RGB", (cols * step_x - gap_px, rows * step_y - gap_px), _GAP)
        draw = ImageDraw.Draw(canvas)
        cells: list[GridCell] = []
        for k, box in enumerate(chunk):
            crop_id = f"{prefix}{k}"
            row, col = divmod(k, cols)
            x0, y0 = col * step_x, row * step_y
            draw.rectangle((x0, y0, x0 + cell_w - 1, y0 + cell_h - 1), fill=_BACKGROUND)
            crop = source.crop(crop_pixels(box, width, height, pad))
            scale = min(tile_px / crop.width, tile_px / crop.height)
            size = (max(1, round(crop.width * scale)), max(1, round(crop.height * scale)))
            crop = crop.resize(size, Image.Resampling.BICUBIC)
            canvas.paste(crop, (x0 + (tile_px - size[0]) // 2, y0 + band + (tile_px - size[1]) // 2))
            draw.rectangle((x0, y0, x0 + cell_w - 1, y0 + band - 1), fill=_BAND)
            draw.text((x0 + 3, y0 + 1), crop_id, fill=_TEXT, font=font)
            y1, x1, y2, x2 = (float(v) for v in box)
            cells.append(GridCell(crop_id, (y1, x1, y2, x2), (x0, y0, x0 + cell_w, y0 + cell_h), start + k))
        grids.append(CropGrid(canvas, tuple(cells)))
    return grids
