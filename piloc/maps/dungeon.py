"""Convert the dungeon data set's PNG images to grids.

The images (640x480 RGBA, from the DRL_robot_exploration project) show free
space in light grey, obstacles in dark grey and the robot's start in yellow.
The conversion, fixed by SPEC "Maps":

1. a pixel is free when the mean of its R, G, B values is above 150 (alpha is
   ignored);
2. crop to the bounding box of the free pixels;
3. pad the crop at the bottom and right with non-free pixels up to a multiple
   of 10 pixels, and cut it into 10x10-pixel blocks; a block is a free cell
   when at least 50 of its 100 pixels are free. (Padding rather than dropping
   or rescaling the partial blocks matched SPEC's statistics best; a partial
   block thus needs 50 free pixels like any other);
4. centre the ``h x w`` block grid in the ``size x size`` grid, at row
   ``(size - h) // 2`` and column ``(size - w) // 2``;
5. keep only the largest 4-connected free component (ties go to the
   component holding the first free cell in row-major order).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from piloc.maps.components import largest_component
from piloc.maps.mapset import MapError

FREE_MEAN_ABOVE = 150
CELL_PIXELS = 10
MIN_FREE_PIXELS = 50


def free_pixels(image: np.ndarray) -> np.ndarray:
    """``[H, W, 3 or 4]`` uint8 image -> ``[H, W]`` bool, True where the mean of R, G, B is above 150."""
    # Compare the sum with 3 * 150 in integers: exact, and no float image.
    rgb_sum = image[..., 0].astype(np.uint16) + image[..., 1] + image[..., 2]
    return rgb_sum > 3 * FREE_MEAN_ABOVE


def pixels_to_blocks(free: np.ndarray) -> np.ndarray:
    """Crop ``[H, W]`` bool free pixels to their bounding box and cut it into cells.

    Returns:
        ``[h, w]`` bool block grid, ``h = ceil(crop_height / 10)`` and
        ``w = ceil(crop_width / 10)``; all False ``[0, 0]`` when no pixel is free.
    """
    rows = np.flatnonzero(free.any(axis=1))
    cols = np.flatnonzero(free.any(axis=0))
    if rows.size == 0:
        return np.zeros((0, 0), dtype=bool)
    crop = free[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    height = -(-crop.shape[0] // CELL_PIXELS)
    width = -(-crop.shape[1] // CELL_PIXELS)
    padded = np.zeros((height * CELL_PIXELS, width * CELL_PIXELS), dtype=bool)
    padded[: crop.shape[0], : crop.shape[1]] = crop
    counts = padded.reshape(height, CELL_PIXELS, width, CELL_PIXELS).sum(axis=(1, 3))
    return counts >= MIN_FREE_PIXELS


def centre(blocks: np.ndarray, size: int, name: str) -> np.ndarray:
    """Place ``[h, w]`` bool ``blocks`` in the middle of a ``[size, size]`` bool obstacle grid.

    Raises:
        MapError: naming ``name`` when ``h`` or ``w`` exceeds ``size``.
    """
    height, width = blocks.shape
    if height > size or width > size:
        raise MapError(f"{name}: map is {height}x{width} cells (rows x columns); it does not fit a {size}x{size} grid")
    grid = np.zeros((size, size), dtype=bool)
    top, left = (size - height) // 2, (size - width) // 2
    grid[top : top + height, left : left + width] = blocks
    return grid


def convert_free_pixels(free: np.ndarray, size: int, name: str) -> tuple[np.ndarray, tuple[int, int]]:
    """Steps 2 to 5 of the conversion, on ``[H, W]`` bool free pixels.

    Returns:
        ``grid``: ``[size, size]`` bool; ``shape``: ``(h, w)`` of the block
        grid before centring (the archive keeps it so that a map can be
        re-centred in another size exactly as a fresh conversion would).

    Raises:
        MapError: naming ``name`` when no pixel is free, no cell is free, or
            the block grid does not fit.
    """
    blocks = pixels_to_blocks(free)
    if not blocks.any():
        raise MapError(f"{name}: no free pixel (RGB mean above {FREE_MEAN_ABOVE}) gives a free {CELL_PIXELS}x{CELL_PIXELS} cell")
    grid = centre(blocks, size, name)
    return largest_component(grid), blocks.shape


def convert_png(path: str | Path, size: int = 60) -> np.ndarray:
    """Convert one dungeon PNG to a ``[size, size]`` bool grid (True = free).

    Raises:
        MapError: naming the file when it has no free pixel or its cells do
            not fit ``size x size``.
    """
    return convert_png_with_shape(path, size)[0]


def convert_png_with_shape(path: str | Path, size: int = 60) -> tuple[np.ndarray, tuple[int, int]]:
    """:func:`convert_png`, also returning the ``(h, w)`` block grid shape."""
    path = Path(path)
    with Image.open(path) as image:
        pixels = np.asarray(image.convert("RGB") if image.mode not in ("RGB", "RGBA") else image)
    return convert_free_pixels(free_pixels(pixels), size, str(path))
