"""Draw maps as RGB images, for looking at them and for docs."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image

from piloc.maps.mapset import MapSet

FREE_RGB = (236, 236, 236)
OBSTACLE_RGB = (48, 48, 48)
GUTTER_RGB = (70, 110, 170)


def _check_scale(scale: int) -> int:
    if isinstance(scale, bool) or not isinstance(scale, (int, np.integer)) or scale < 1:
        raise ValueError(f"scale={scale!r} is not allowed; scale must be an int >= 1 (pixels per cell)")
    return int(scale)


def map_to_rgb(grid: np.ndarray, scale: int = 8) -> np.ndarray:
    """``[H, W]`` bool grid -> ``[H * scale, W * scale, 3]`` uint8 image, free cells light."""
    grid = np.asarray(grid, dtype=bool)
    if grid.ndim != 2:
        raise ValueError(f"map_to_rgb needs a 2-D grid, got shape {grid.shape}")
    scale = _check_scale(scale)
    rgb = np.where(grid[..., None], np.uint8(FREE_RGB), np.uint8(OBSTACLE_RGB)).astype(np.uint8)
    return np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)


def mapset_sheet(
    mapset: MapSet,
    indices: Sequence[int] | None = None,
    columns: int = 8,
    scale: int = 4,
    gutter: int = 2,
) -> np.ndarray:
    """Tile maps ``indices`` (default: all) of ``mapset`` in rows of ``columns``.

    Returns:
        ``[rows * (N * scale + gutter) + gutter, cols * (N * scale + gutter) + gutter, 3]``
        uint8, with ``rows = ceil(len(indices) / columns)`` and
        ``cols = min(columns, len(indices))``; empty tiles and gutters are blue.
    """
    indices = list(range(len(mapset))) if indices is None else [int(i) for i in indices]
    if not indices:
        raise ValueError("mapset_sheet needs at least one map index")
    if columns < 1 or gutter < 0:
        raise ValueError(f"columns={columns}, gutter={gutter}: columns must be >= 1 and gutter >= 0")
    tile = mapset.size * _check_scale(scale)
    cols = min(columns, len(indices))
    rows = -(-len(indices) // cols)
    sheet = np.empty((rows * (tile + gutter) + gutter, cols * (tile + gutter) + gutter, 3), dtype=np.uint8)
    sheet[:] = GUTTER_RGB
    for position, index in enumerate(indices):
        top = gutter + (position // cols) * (tile + gutter)
        left = gutter + (position % cols) * (tile + gutter)
        sheet[top : top + tile, left : left + tile] = map_to_rgb(mapset[index], scale)
    return sheet


def save_png(rgb: np.ndarray, path: str | Path) -> Path:
    """Write ``[H, W, 3]`` uint8 ``rgb`` to ``path`` as PNG (making parent folders); returns the path."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"save_png needs an [H, W, 3] uint8 image, got shape {rgb.shape} dtype {rgb.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path, format="PNG")
    return path
