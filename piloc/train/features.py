"""What every model reads off an observation: the agent's cell, its action mask, egocentric views.

All functions are batched over leading dimensions and use the observation
codes of :mod:`piloc.env`: ``M_o`` 0 free / 127 unknown / 255 obstacle;
``M_e`` 0..250 time-mark codes, 255 never seen; trail 255 now, 170 and 85
the two steps before.

Egocentric views are cut so that the agent's cell is always the centre
cell: a policy that reads them sees the same input wherever on the map the
same surroundings occur, and works on any map size (the view's size is a
setting, not the map's).
"""

from __future__ import annotations

import torch

# The action mask is part of the env's observation contract; models read it from the same function.
from piloc.env.action_mask import action_mask, agent_cells  # noqa: F401 - re-exported for the models
from piloc.sim.kernels import CODE_FREE, CODE_OBSTACLE

#: Logit of a refused move: low enough that exp() is 0, finite so that 0 * logit is 0 in the entropy.
MASKED_LOGIT = -1e9
#: M_e codes at or below this are time marks (250 = saturated); 255 = never seen.
MARK_CODE_MAX = 250


def apply_mask(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """float32 ``logits`` [..., 4] with the refused moves (``mask`` False) set to :data:`MASKED_LOGIT`."""
    return logits.float().masked_fill(~mask, MASKED_LOGIT)


def _gather_cells(table: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """``table[k, rows[k, a, i], cols[k, a, j]]`` for channels-last ``table`` [K, P, Q, C].

    Args:
        rows: int64 [K, A, S], indices into ``table``'s second axis.
        cols: int64 [K, A, T], indices into its third axis.
    Returns:
        [K, A, S, T, C]: one flat ``index_select``, much faster than the
        equivalent broadcast advanced indexing.
    """
    k, p, q, channels = table.shape
    base = torch.arange(k, device=rows.device)[:, None, None, None] * (p * q)
    index = base + rows[:, :, :, None] * q + cols[:, :, None, :]                   # [K, A, S, T]
    picked = table.reshape(k * p * q, channels).index_select(0, index.reshape(-1))
    return picked.reshape(*index.shape, channels)


def crop_around(maps: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, radius: int,
                fill: tuple[int, ...]) -> torch.Tensor:
    """Square crops centred on given cells, channels last.

    Args:
        maps: [K, C, N, N] (any dtype; the observation's uint8 codes are cheapest).
        rows: int64 [K, A], the centre rows of A crops per map.
        cols: int64 [K, A], their columns.
        radius: the crop is ``2 * radius + 1`` cells wide.
        fill: one value per channel for cells off the grid.
    Returns:
        [K, A, S, S, C], ``S = 2 * radius + 1``; element ``[k, a, i, j]`` is
        cell ``(rows[k, a] - radius + i, cols[k, a] - radius + j)``.
    """
    k, channels, n, _ = maps.shape
    padded = torch.empty((k, n + 2 * radius, n + 2 * radius, channels), dtype=maps.dtype, device=maps.device)
    padded[:] = torch.tensor(fill, dtype=maps.dtype, device=maps.device)
    padded[:, radius:radius + n, radius:radius + n] = maps.permute(0, 2, 3, 1)
    offsets = torch.arange(2 * radius + 1, device=maps.device)
    # In padded coordinates the crop of a cell starts at the cell itself.
    return _gather_cells(padded, rows[:, :, None] + offsets, cols[:, :, None] + offsets)


def code_channels(obstacles: torch.Tensor, marks: torch.Tensor) -> list[torch.Tensor]:
    """float32 free, obstacle and staleness planes from uint8 ``M_o`` and ``M_e`` codes (same shapes).

    Staleness is the time-mark code / 250 on free cells that have been seen
    (0 just seen, 1 saturated), 0 elsewhere; unknown cells are the ones that
    are neither free nor obstacle.
    """
    free = obstacles == CODE_FREE
    stale = torch.where(free & (marks <= MARK_CODE_MAX), marks.to(torch.float32) * (1.0 / MARK_CODE_MAX), 0.0)
    return [free.to(torch.float32), (obstacles == CODE_OBSTACLE).to(torch.float32), stale]


#: Codes of off-grid cells for crops of (M_o, M_e, trail): obstacle, never seen, no trail.
CROP_FILL = (CODE_OBSTACLE, 255, 0)


def block_means_around(planes: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, block: int, window: int,
                       off_grid: torch.Tensor) -> torch.Tensor:
    """A coarse egocentric view: means over ``block`` x ``block`` cells, aligned on the agent.

    Block ``(i, j)`` of the ``window`` x ``window`` view covers rows
    ``row + block * (i - window // 2) - block // 2`` and the ``block - 1``
    after it (columns likewise), so the centre block holds the agent's cell
    and the view shifts with the agent one cell at a time. Cells off the
    grid count with the channel's ``off_grid`` value. Computed from integral
    images: four gathers per block, whatever its size.

    Args:
        planes: float32 [K, C, N, N].
        rows: int64 [K, A], the agents' rows (A views per map).
        cols: int64 [K, A], their columns.
        block: block side in cells.
        window: view side in blocks (odd).
        off_grid: float32 [C], the value of an off-grid cell per channel.
    Returns:
        float32 [K, A, window, window, C].
    """
    k, channels, n, _ = planes.shape
    integral = torch.zeros((k, n + 1, n + 1, channels), dtype=torch.float32, device=planes.device)
    integral[:, 1:, 1:] = planes.permute(0, 2, 3, 1).cumsum(1).cumsum(2)
    offsets = block * (torch.arange(window, device=planes.device) - window // 2) - block // 2
    top = (rows[:, :, None] + offsets).clamp(0, n)                                  # [K, A, W]
    bottom = (rows[:, :, None] + offsets + block).clamp(0, n)
    left = (cols[:, :, None] + offsets).clamp(0, n)
    right = (cols[:, :, None] + offsets + block).clamp(0, n)
    inside = (_gather_cells(integral, bottom, right) - _gather_cells(integral, top, right)
              - _gather_cells(integral, bottom, left) + _gather_cells(integral, top, left))
    area = ((bottom - top)[:, :, :, None] * (right - left)[:, :, None, :]).to(torch.float32)  # [K, A, W, W]
    outside = (block * block - area)[..., None] * off_grid
    return (inside + outside) * (1.0 / (block * block))


#: Off-grid values of the free, obstacle and staleness planes: not free, obstacle, no staleness.
MAP_FILL = (0.0, 1.0, 0.0)
