"""4-connected components of boolean grids.

Every map source in :mod:`piloc.maps` keeps one connected free region, so that
each free cell can reach every other; this module is the one place that
defines "connected" (4-neighbourhood: left, up, right, down, as the agents
move).
"""

from __future__ import annotations

from collections import deque

import numpy as np


def label_components(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Label the 4-connected components of the True cells of ``grid``.

    Args:
        grid: ``[H, W]`` bool, True = free cell.

    Returns:
        ``labels``: ``[H, W]`` int32, ``-1`` on False cells, else the
        component number. Components are numbered in row-major order of
        their first cell, so component 0 holds the first free cell.
        ``sizes``: ``[K]`` int64, the cell count of each component.
    """
    grid = np.asarray(grid, dtype=bool)
    if grid.ndim != 2:
        raise ValueError(f"label_components needs a 2-D grid, got shape {grid.shape}")
    height, width = grid.shape
    # Breadth-first search over a flat copy with a one-cell False border, so
    # neighbours are fixed offsets and need no bounds checks. Plain Python
    # lists: scalar numpy indexing would be several times slower, and maps
    # are small enough that this keeps the project free of scipy.
    stride = width + 2
    padded = np.pad(grid, 1).ravel()
    free = padded.tolist()
    flat_labels = [-1] * len(free)
    offsets = (-stride, stride, -1, 1)
    sizes: list[int] = []
    for start in np.flatnonzero(padded).tolist():
        if flat_labels[start] >= 0:
            continue
        label = len(sizes)
        flat_labels[start] = label
        queue = deque([start])
        count = 0
        while queue:
            cell = queue.popleft()
            count += 1
            for offset in offsets:
                neighbour = cell + offset
                if free[neighbour] and flat_labels[neighbour] < 0:
                    flat_labels[neighbour] = label
                    queue.append(neighbour)
        sizes.append(count)
    labels = np.asarray(flat_labels, dtype=np.int32).reshape(height + 2, stride)[1:-1, 1:-1].copy()
    return labels, np.asarray(sizes, dtype=np.int64)


def largest_component(grid: np.ndarray) -> np.ndarray:
    """Keep only the largest 4-connected component of ``grid``.

    Ties go to the component that contains the first free cell in row-major
    order (``np.argmax`` returns the lowest component number, and components
    are numbered by their first cell), so the result does not depend on the
    search order.

    Args:
        grid: ``[H, W]`` bool.

    Returns:
        ``[H, W]`` bool, a new array; all False when ``grid`` has no True cell.
    """
    labels, sizes = label_components(grid)
    if sizes.size == 0:
        return np.zeros(labels.shape, dtype=bool)
    return labels == int(np.argmax(sizes))


def is_connected(grid: np.ndarray) -> bool:
    """True when the True cells of ``[H, W]`` bool ``grid`` form exactly one 4-connected component."""
    _, sizes = label_components(grid)
    return sizes.size == 1
