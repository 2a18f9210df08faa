"""A batch of square occupancy maps and the checks every map must pass.

A map is an ``N x N`` grid of free cells (True) and obstacles (False); cells
outside the grid count as obstacles. :class:`MapSet` holds ``M`` maps of one
size with a name each, so that an error or an evaluation log can say which
map it is about.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from piloc.sim.grids import as_bool


class MapError(ValueError):
    """A map is malformed or unusable; the message names the map."""


def validate_grid(grid: np.ndarray, name: str, size: int | None = None, min_free: int = 1) -> np.ndarray:
    """Check one map and return it as a bool grid.

    Args:
        grid: ``[N, N]`` bool, or a numeric array holding only 0 and 1.
        name: the map's name, used in the error message.
        size: the ``N`` the map must have; ``None`` accepts any square size.
        min_free: the fewest free cells allowed (at least 1: a map with no
            free cell is always rejected).

    Returns:
        ``[N, N]`` bool, the grid itself when it already is bool.

    Raises:
        MapError: naming the map, when the grid is not 2-D, not square, not
            bool-like, of the wrong size, without a free cell, or with fewer
            than ``min_free`` free cells.
    """
    grid = np.asarray(grid)
    if grid.ndim != 2 or grid.shape[0] != grid.shape[1]:
        raise MapError(f"map {name!r}: grid has shape {grid.shape}; a map must be a 2-D square N x N grid")
    grid = as_bool(grid, name, MapError)
    if size is not None and grid.shape[0] != size:
        raise MapError(f"map {name!r}: grid is {grid.shape[0]}x{grid.shape[1]}; this batch needs {size}x{size}")
    free = int(np.count_nonzero(grid))
    if free == 0:
        raise MapError(f"map {name!r}: grid has no free cell; a map needs at least one free (True) cell")
    if free < min_free:
        raise MapError(
            f"map {name!r}: grid has {free} free cells; at least {min_free} are needed "
            "(one per agent and target)"
        )
    return grid


@dataclass(frozen=True)
class MapSet:
    """``M`` maps of one size, each with a name.

    Attributes:
        grids: ``[M, N, N]`` bool, True = free cell. Stored read-only, so a
            cached map set cannot be changed by one of its users.
        names: ``M`` names, one per map, e.g. ``"dungeon/test/img_10000"``.
        source: where the maps came from (a file, a directory, a generator).
    """

    grids: np.ndarray
    names: tuple[str, ...]
    source: str

    def __post_init__(self) -> None:
        grids = np.asarray(self.grids)
        if grids.ndim != 3 or grids.shape[1] != grids.shape[2]:
            raise MapError(f"map set {self.source!r}: grids have shape {grids.shape}; expected [M, N, N]")
        if grids.dtype != bool:
            raise MapError(f"map set {self.source!r}: grids have dtype {grids.dtype}; expected bool")
        names = tuple(self.names)
        if len(names) != grids.shape[0]:
            raise MapError(f"map set {self.source!r}: {grids.shape[0]} grids but {len(names)} names; need one name per grid")
        # A view, so that freezing it leaves the caller's array writable.
        frozen = grids.view()
        frozen.flags.writeable = False
        object.__setattr__(self, "grids", frozen)
        object.__setattr__(self, "names", names)

    @property
    def size(self) -> int:
        """``N``, the side of every grid."""
        return int(self.grids.shape[1])

    def __len__(self) -> int:
        return int(self.grids.shape[0])

    def __getitem__(self, index: int) -> np.ndarray:
        """Map ``index`` as an ``[N, N]`` bool read-only array."""
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"MapSet index must be an int, got {type(index).__name__}; use subset() for several maps")
        return self.grids[index]

    def subset(self, indices: Sequence[int] | np.ndarray) -> MapSet:
        """A new map set holding maps ``indices`` (1-D ints, in that order)."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        return MapSet(self.grids[indices], tuple(self.names[i] for i in indices), self.source)

    def free_counts(self) -> np.ndarray:
        """``[M]`` int64, the number of free cells of each map."""
        return np.count_nonzero(self.grids, axis=(1, 2)).astype(np.int64)

    def validate(self, n_agents: int, n_targets: int, size: int) -> None:
        """Check that every map suits a batch of ``size x size`` maps with
        ``n_agents`` agents and ``n_targets`` targets.

        Raises:
            MapError: naming the first map that is unusable.
        """
        if len(self) == 0:
            raise MapError(f"map set {self.source!r} is empty; a batch needs at least one map")
        for grid, name in zip(self.grids, self.names):
            validate_grid(grid, name, size=size, min_free=n_agents + n_targets)
