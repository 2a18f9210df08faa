"""Read MovingAI benchmark ``.map`` files.

The format (https://movingai.com/benchmarks/formats.html)::

    type octile
    height H
    width W
    map
    <H rows of W characters>

``.`` ``G`` ``S`` are free; ``@`` ``O`` ``T`` ``W`` are blocked (out of
bounds, trees and water all stop a ground robot). Any other character is an
error rather than a guess. Maps are not square in general: each is centred in
an ``N x N`` grid of obstacles, ``N`` being ``size`` or, when ``size`` is
``None``, the largest side among the maps read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from piloc.maps.components import largest_component
from piloc.maps.dungeon import centre
from piloc.maps.mapset import MapError, MapSet

FREE_CHARS = ".GS"
BLOCKED_CHARS = "@OTW"
_HEADER_KEYS = ("type", "height", "width")


def parse_movingai(text: str, name: str) -> np.ndarray:
    """Parse the text of one ``.map`` file.

    Args:
        text: the file's contents.
        name: the file's name, for error messages.

    Returns:
        ``[H, W]`` bool, True = free.

    Raises:
        MapError: naming the file and line for a bad header, a row of the
            wrong length, a missing row, or a character outside ``.GS@OTW``.
    """
    lines = text.splitlines()
    header: dict[str, str] = {}
    line_no = 0
    for line_no, line in enumerate(lines, start=1):
        words = line.split()
        if not words:
            continue
        if words[0] == "map" and len(words) == 1:
            break
        if words[0] not in _HEADER_KEYS or len(words) != 2:
            raise MapError(
                f"{name} line {line_no}: unexpected header line {line!r}; expected 'type octile', "
                "'height H', 'width W' then 'map'"
            )
        header[words[0]] = words[1]
    else:
        raise MapError(f"{name}: no 'map' line; a MovingAI file has 'type', 'height', 'width' and 'map' lines before the rows")
    for key in ("height", "width"):
        if key not in header:
            raise MapError(f"{name}: header has no '{key}' line before 'map'")
        if not header[key].isdigit() or int(header[key]) < 1:
            raise MapError(f"{name}: header '{key} {header[key]}' is not a positive integer")
    height, width = int(header["height"]), int(header["width"])
    rows = lines[line_no : line_no + height]
    if len(rows) < height:
        raise MapError(f"{name}: header says height {height} but the file has {len(rows)} map rows")
    grid = np.zeros((height, width), dtype=bool)
    allowed = set(FREE_CHARS + BLOCKED_CHARS)
    for row_index, row in enumerate(rows):
        file_line = line_no + 1 + row_index
        if len(row) != width:
            raise MapError(f"{name} line {file_line}: row has {len(row)} characters; header says width {width}")
        for col, char in enumerate(row):
            if char not in allowed:
                raise MapError(
                    f"{name} line {file_line} column {col + 1}: character {char!r} is not MovingAI terrain; "
                    f"allowed: free {' '.join(FREE_CHARS)}, blocked {' '.join(BLOCKED_CHARS)}"
                )
        grid[row_index] = [char in FREE_CHARS for char in row]
    trailing = [extra for extra in lines[line_no + height :] if extra.strip()]
    if trailing:
        raise MapError(f"{name}: {len(trailing)} non-empty lines after the {height} map rows; header says height {height}")
    return grid


def load_movingai(path: str | Path, size: int | None = None, keep_largest_component: bool = False) -> MapSet:
    """Load one ``.map`` file, or every ``*.map`` file of a folder (sorted by name).

    Args:
        path: a ``.map`` file or a folder of them.
        size: grid side ``N``; smaller maps are centred (rows at
            ``(N - H) // 2``, columns at ``(N - W) // 2``) among obstacles.
            ``None`` uses the largest side among the maps.
        keep_largest_component: keep only the largest 4-connected free
            region of each map (as the dungeon maps do). Off by default, so
            the map is what the file says.

    Returns:
        :class:`MapSet` of ``[M, N, N]`` bool grids, named ``"movingai/<stem>"``.

    Raises:
        MapError: naming the file for any format error, for a map larger
            than ``size``, or for a folder without ``.map`` files.
        FileNotFoundError: when ``path`` does not exist.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.map"))
        if not files:
            raise MapError(f"{path}: folder holds no .map file")
    elif path.is_file():
        files = [path]
    else:
        raise FileNotFoundError(f"MovingAI map {path} does not exist; give a .map file or a folder of them")
    grids = [parse_movingai(file.read_text(encoding="ascii", errors="replace"), str(file)) for file in files]
    if size is None:
        size = max(max(grid.shape) for grid in grids)
    grids = [centre(grid, size, str(file)) for grid, file in zip(grids, files)]
    if keep_largest_component:
        grids = [largest_component(grid) for grid in grids]
    names = tuple(f"movingai/{file.stem}" for file in files)
    return MapSet(np.stack(grids), names, str(path))
