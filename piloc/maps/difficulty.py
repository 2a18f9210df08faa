"""How far apart a map's free cells lie, and a training draw that shows the far-reaching maps more often.

Where the learned policy fails, a room is left unseen at the end of a
long map: on 2,000 training-split scenarios of the shipped ``piloc.pt``,
12 of its 20 failures came from the fifth of maps whose free space reaches
furthest, 10 from the longest tenth (``docs/how-to/train.md``, "Long maps
more often"). The measure is
the free space's *diameter*: the most 4-connected moves a shortest path
between two free cells of the map needs.

:func:`free_space_diameters` estimates it for a whole map set at once by
a double sweep (breadth-first search from one free cell, then again from
the cell found furthest away). The estimate is exact for maps whose free
space is a tree and a lower bound otherwise; it is the same number on every
run, which is all a ranking needs.

:func:`emphasise_long_maps` builds the training map pool in which the
longest ``fraction`` of maps fills ``share`` of the draw, by repeating maps:
the simulator draws a pool entry uniformly, so a map listed ``k`` times is
drawn ``k`` times as often.
"""

from __future__ import annotations

import numpy as np

from piloc.maps.mapset import MapSet


def _sweep(free: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first search from one cell per map, all maps at once.

    Args:
        free: bool [M, N, N], True = free cell.
        start: bool [M, N, N], exactly one True cell per map (a free one).
    Returns:
        ``(eccentricity int64 [M], furthest bool [M, N, N])``: the most moves
        to any cell reached, and the cells reached last (the furthest ones).
    """
    reached = start.copy()
    front = start.copy()
    furthest = start.copy()
    eccentricity = np.zeros(free.shape[0], dtype=np.int64)
    while True:
        grown = np.zeros_like(front)
        grown[:, 1:] |= front[:, :-1]
        grown[:, :-1] |= front[:, 1:]
        grown[:, :, 1:] |= front[:, :, :-1]
        grown[:, :, :-1] |= front[:, :, 1:]
        grown &= free & ~reached
        growing = grown.any(axis=(1, 2))
        if not growing.any():
            return eccentricity, furthest
        reached |= grown
        eccentricity += growing
        furthest[growing] = grown[growing]
        front = grown


def _one_cell(cells: np.ndarray) -> np.ndarray:
    """bool [M, N, N] with only the first True cell (row-major) of each map of ``cells`` kept."""
    m, n, _ = cells.shape
    first = cells.reshape(m, -1).argmax(axis=1)
    single = np.zeros((m, n * n), dtype=bool)
    single[np.arange(m), first] = True
    return single.reshape(m, n, n)


def free_space_diameters(grids: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """int64 [M]: the double-sweep diameter of each map's free space (see the module doc).

    Args:
        grids: bool [M, N, N], True = free cell; each map needs a free cell and
            should be connected (the shipped maps are): only the part holding the
            first free cell in row-major order is measured.
        chunk: maps searched together (bounds the memory: about 6 bool grids per map).
    """
    grids = np.asarray(grids, dtype=bool)
    if grids.ndim != 3 or grids.shape[1] != grids.shape[2]:
        raise ValueError(f"grids have shape {grids.shape}; expected [M, N, N]")
    empty = ~grids.any(axis=(1, 2))
    if empty.any():
        raise ValueError(f"map {int(np.argmax(empty))} has no free cell; every map needs one")
    diameters = np.zeros(grids.shape[0], dtype=np.int64)
    for low in range(0, grids.shape[0], chunk):
        free = grids[low:low + chunk]
        _, furthest = _sweep(free, _one_cell(free))
        diameters[low:low + chunk], _ = _sweep(free, _one_cell(furthest))
    return diameters


def long_maps(diameters: np.ndarray, fraction: float) -> np.ndarray:
    """bool [M]: the ``ceil(fraction * M)`` maps of largest diameter (ties broken by map order, the same on every run)."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"maps.long_map_fraction={fraction} must lie strictly between 0 and 1")
    m = len(diameters)
    n_long = int(np.ceil(fraction * m))
    if n_long >= m:
        raise ValueError(f"maps.long_map_fraction={fraction} makes every one of the {m} maps a long map; "
                         "lower it so some maps stay ordinary")
    is_long = np.zeros(m, dtype=bool)
    is_long[np.argsort(-np.asarray(diameters), kind="stable")[:n_long]] = True
    return is_long


def long_map_repeats(diameters: np.ndarray, fraction: float, share: float) -> np.ndarray:
    """int64 [M]: how many times each map enters the training pool.

    A long map (:func:`long_maps`) is listed ``round(w)`` times and every
    other map once, with ``w`` the weight that gives the long maps ``share``
    of the draw; when ``w < 1`` the other maps are listed ``round(1 / w)``
    times instead. Rounding makes the realised share (:func:`pool_share`)
    close to ``share``, not equal to it.
    """
    is_long = long_maps(diameters, fraction)
    if not 0.0 < share < 1.0:
        raise ValueError(f"maps.long_map_share={share} must lie strictly between 0 and 1 (0 turns the emphasis off)")
    n_long = int(is_long.sum())
    weight = share / (1.0 - share) * (len(diameters) - n_long) / n_long
    repeats = np.ones(len(diameters), dtype=np.int64)
    if weight >= 1.0:
        repeats[is_long] = int(round(weight))
    else:
        repeats[~is_long] = int(round(1.0 / weight))
    return repeats


def pool_share(repeats: np.ndarray, diameters: np.ndarray, fraction: float) -> float:
    """The share of pool entries that are long maps (what the draw gives them), for ``repeats`` of :func:`long_map_repeats`."""
    return float(repeats[long_maps(diameters, fraction)].sum() / repeats.sum())


def emphasise_long_maps(maps: MapSet, fraction: float, share: float) -> tuple[MapSet, float]:
    """The training pool in which the longest ``fraction`` of ``maps`` fills about ``share`` of the draw.

    Returns:
        ``(pool, realised share)``: a :class:`MapSet` listing every map of
        ``maps`` (in their order, each one ``repeats`` times in a row; see
        :func:`long_map_repeats`), and the share of its entries that are long maps.
    """
    diameters = free_space_diameters(maps.grids)
    repeats = long_map_repeats(diameters, fraction, share)
    pool = maps.subset(np.repeat(np.arange(len(maps)), repeats))
    return pool, pool_share(repeats, diameters, fraction)
