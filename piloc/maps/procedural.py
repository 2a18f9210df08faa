"""Seeded rooms-and-corridors maps of any size.

Rectangular rooms are dropped at random, one wall cell apart, inside a
one-cell obstacle border; each new room is joined to the nearest earlier room
by an L-shaped corridor one cell wide. Every room joins the rooms before it,
so all free cells form one 4-connected region.

Map ``i`` draws from ``numpy.random.default_rng([seed, i])``: it is the same
map whatever ``count`` is, and maps can be generated in any order.
"""

from __future__ import annotations

import numpy as np

from piloc.maps.components import largest_component
from piloc.maps.mapset import MapSet

MIN_SIZE = 8


def _check_int(key: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"generate_rooms: {key}={value!r} is not allowed; {key} must be an int {allowed}")
    return int(value)


def _carve_corridor(grid: np.ndarray, start: tuple[int, int], end: tuple[int, int], horizontal_first: bool) -> None:
    (row0, col0), (row1, col1) = start, end
    corner = (row0, col1) if horizontal_first else (row1, col0)
    for (ra, ca), (rb, cb) in ((start, corner), (corner, end)):
        grid[min(ra, rb) : max(ra, rb) + 1, min(ca, cb) : max(ca, cb) + 1] = True


def rooms_grid(rng: np.random.Generator, size: int, max_rooms: int, room_min: int, room_max: int, attempts: int) -> np.ndarray:
    """One rooms-and-corridors map.

    Returns:
        ``[size, size]`` bool, True = free, one 4-connected free region.
    """
    grid = np.zeros((size, size), dtype=bool)
    rooms_mask = np.zeros((size, size), dtype=bool)
    centres: list[tuple[int, int]] = []
    largest = min(room_max, size - 2)
    for _ in range(attempts):
        if len(centres) == max_rooms:
            break
        height, width = rng.integers(room_min, largest + 1, size=2)
        top = int(rng.integers(1, size - 1 - height + 1))
        left = int(rng.integers(1, size - 1 - width + 1))
        # One wall cell between rooms, so they read as separate rooms.
        if rooms_mask[top - 1 : top + height + 1, left - 1 : left + width + 1].any():
            continue
        rooms_mask[top : top + height, left : left + width] = True
        grid[top : top + height, left : left + width] = True
        centre = (top + int(height) // 2, left + int(width) // 2)
        if centres:
            distances = [abs(r - centre[0]) + abs(c - centre[1]) for r, c in centres]
            nearest = centres[int(np.argmin(distances))]
            _carve_corridor(grid, nearest, centre, horizontal_first=bool(rng.integers(2)))
        centres.append(centre)
    # A no-op by construction; kept so the guarantee does not rest on it.
    return largest_component(grid)


def generate_rooms(
    count: int,
    size: int = 60,
    seed: int = 0,
    *,
    max_rooms: int | None = None,
    room_min: int | None = None,
    room_max: int | None = None,
    attempts: int | None = None,
) -> MapSet:
    """``count`` seeded rooms-and-corridors maps of ``size x size`` cells.

    Args:
        count: number of maps (>= 0).
        size: grid side ``N`` (>= 8).
        seed: non-negative int; map ``i`` depends only on ``(seed, i)`` and
            the other arguments.
        max_rooms: most rooms per map; default ``max(4, size * size // 300)``
            (12 at ``N = 60``), so that larger maps get more rooms, not
            larger ones, and keep about the same share of free cells.
        room_min: smallest room side in cells; default 3 (2 below ``N = 20``).
        room_max: largest room side in cells; default
            ``min(10, max(room_min + 1, size // 6))`` (3 below ``N = 20``).
        attempts: room placements tried per map; default ``20 * max_rooms``.

    Returns:
        :class:`MapSet` of ``[count, size, size]`` bool grids named
        ``"rooms/s{seed}/{i}"``.

    Raises:
        ValueError: naming the argument and its allowed range.
    """
    count = _check_int("count", count, 0)
    size = _check_int("size", size, MIN_SIZE)
    seed = _check_int("seed", seed, 0)
    default_min = 2 if size < 20 else 3
    room_min = _check_int("room_min", default_min if room_min is None else room_min, 1, size - 2)
    default_max = min(10, max(room_min + 1, size // 6))
    room_max = _check_int("room_max", default_max if room_max is None else room_max, room_min)
    max_rooms = _check_int("max_rooms", max(4, size * size // 300) if max_rooms is None else max_rooms, 1)
    attempts = _check_int("attempts", 20 * max_rooms if attempts is None else attempts, 1)
    grids = np.zeros((count, size, size), dtype=bool)
    for index in range(count):
        rng = np.random.default_rng([seed, index])
        grids[index] = rooms_grid(rng, size, max_rooms, room_min, room_max, attempts)
    names = tuple(f"rooms/s{seed}/{index}" for index in range(count))
    return MapSet(grids, names, f"generate_rooms(size={size}, seed={seed})")
