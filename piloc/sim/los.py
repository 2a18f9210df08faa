"""Line of sight: which cells lie between an agent and a cell it looks at.

The rule (SPEC "Sensing"): a cell at Euclidean distance at most ``v`` is
seen when no obstacle lies strictly between the two cell centres on the
straight segment joining them. "Between" is the conservative supercover: every
cell whose *closed* unit square the segment touches, other than the two
endpoint cells. A segment through a corner where two cells meet therefore
counts both, so agents cannot see through diagonal gaps between walls.
Cells off the grid are obstacles.

The geometry depends only on the offset, so it is computed once per radius
with exact rational arithmetic and flattened into tables that the Taichi
kernels and the numpy reference both read.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np


def _segment_touches_square(dy: int, dx: int, cy: int, cx: int) -> bool:
    """Does the segment (0,0)-(dy,dx) touch the closed square of cell (cy,cx)?

    Liang-Barsky clipping of the parametric segment ``s * (dy, dx)``,
    ``s`` in [0, 1], against ``[cy-1/2, cy+1/2] x [cx-1/2, cx+1/2]``.
    """
    s_low, s_high = Fraction(0), Fraction(1)
    half = Fraction(1, 2)
    for direction, centre in ((dy, cy), (dx, cx)):
        low, high = centre - half, centre + half
        if direction == 0:
            if not (low <= 0 <= high):
                return False
            continue
        s0, s1 = Fraction(low, 1) / direction, Fraction(high, 1) / direction
        if s0 > s1:
            s0, s1 = s1, s0
        s_low, s_high = max(s_low, s0), min(s_high, s1)
        if s_low > s_high:
            return False
    return True


@functools.lru_cache(maxsize=None)
def cells_between(dy: int, dx: int) -> tuple[tuple[int, int], ...]:
    """Offsets of the cells strictly between (0,0) and (dy,dx), nearest first."""
    found = []
    for cy in range(min(0, dy), max(0, dy) + 1):
        for cx in range(min(0, dx), max(0, dx) + 1):
            if (cy, cx) in ((0, 0), (dy, dx)):
                continue
            if _segment_touches_square(dy, dx, cy, cx):
                found.append((cy, cx))
    found.sort(key=lambda cell: (cell[0] ** 2 + cell[1] ** 2, cell))
    return tuple(found)


def view_offsets(radius: float) -> list[tuple[int, int]]:
    """Offsets within Euclidean ``radius``, in row-major order (the agent's own cell first)."""
    reach = int(math.floor(radius))
    offsets = [
        (dy, dx)
        for dy in range(-reach, reach + 1)
        for dx in range(-reach, reach + 1)
        if dy * dy + dx * dx <= radius * radius
    ]
    offsets.sort(key=lambda o: (o != (0, 0), o))
    return offsets


@dataclass(frozen=True)
class SightTable:
    """Flattened line-of-sight geometry for one view radius.

    Attributes:
        offsets: int32 [K, 2], (row, col) offsets of every cell in view range.
        rays: int32 [K, L, 2], the cells strictly between the agent and
            ``offsets[k]``; only the first ``ray_lengths[k]`` rows are used.
        ray_lengths: int32 [K].
        index: int32 [2R+1, 2R+1], ``index[dy+R, dx+R]`` is ``k`` for an
            offset in range and -1 outside it; ``R = floor(radius)``.
    """

    radius: float
    offsets: np.ndarray
    rays: np.ndarray
    ray_lengths: np.ndarray
    index: np.ndarray

    @property
    def reach(self) -> int:
        return int(math.floor(self.radius))


@functools.lru_cache(maxsize=None)
def sight_table(radius: float) -> SightTable:
    """Build (once per radius) the line-of-sight tables for ``radius``."""
    offsets = view_offsets(radius)
    rays = [cells_between(dy, dx) for dy, dx in offsets]
    longest = max(1, max(len(ray) for ray in rays))
    ray_array = np.zeros((len(offsets), longest, 2), dtype=np.int32)
    for k, ray in enumerate(rays):
        if ray:
            ray_array[k, : len(ray)] = ray
    reach = int(math.floor(radius))
    index = np.full((2 * reach + 1, 2 * reach + 1), -1, dtype=np.int32)
    for k, (dy, dx) in enumerate(offsets):
        index[dy + reach, dx + reach] = k
    return SightTable(
        radius=radius,
        offsets=np.asarray(offsets, dtype=np.int32).reshape(-1, 2),
        rays=ray_array,
        ray_lengths=np.asarray([len(r) for r in rays], dtype=np.int32),
        index=index,
    )


@dataclass(frozen=True)
class SightMasks:
    """The same geometry as bit masks, for testing all rays of a view at once.

    Attributes:
        domain: int32 [D, 2], every offset a view can depend on: the K view
            offsets first, in :class:`SightTable` order, then any ray cell
            that is not itself in range.
        rays: uint32 [K, W], bit ``d % 32`` of word ``d // 32`` set when
            ``domain[d]`` lies strictly between the agent and offset ``k``;
            ``W = ceil(D / 32)``.

    With ``blocked`` the same bits set for the domain cells that are
    obstacles or off the grid, offset ``k`` on the grid is seen exactly when
    ``rays[k] & blocked`` is zero in every word.
    """

    domain: np.ndarray
    rays: np.ndarray

    @property
    def words(self) -> int:
        return self.rays.shape[1]


@functools.lru_cache(maxsize=None)
def sight_masks(radius: float) -> SightMasks:
    """Build (once per radius) the bit-mask form of :func:`sight_table`."""
    table = sight_table(radius)
    domain = [tuple(offset) for offset in table.offsets.tolist()]
    position = {offset: d for d, offset in enumerate(domain)}
    for k, length in enumerate(table.ray_lengths):
        for cell in table.rays[k, :length].tolist():
            if tuple(cell) not in position:
                position[tuple(cell)] = len(domain)
                domain.append(tuple(cell))
    words = -(-len(domain) // 32)
    rays = np.zeros((len(table.offsets), words), dtype=np.uint32)
    for k, length in enumerate(table.ray_lengths):
        for cell in table.rays[k, :length].tolist():
            d = position[tuple(cell)]
            rays[k, d // 32] |= np.uint32(1 << (d % 32))
    return SightMasks(domain=np.asarray(domain, dtype=np.int32).reshape(-1, 2), rays=rays)
