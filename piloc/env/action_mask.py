"""Which moves an agent's own map allows: the action mask every client of the env can read.

``action_mask`` is what the masked models apply to their logits
(:mod:`piloc.train.features`) and what :class:`piloc.env.pettingzoo.PilocParallelEnv`
puts in each observation as ``"action_mask"``, the name PettingZoo and
TorchRL clients look for. It reads the agent's own obstacle map only, so a
policy that uses it stays decentralised.
"""

from __future__ import annotations

import torch

from piloc.sim.kernels import CODE_OBSTACLE, MOVE_COLS, MOVE_ROWS


def agent_cells(trail: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each agent's (row, col), read off its trail channel.

    Args:
        trail: uint8 [..., N, N], 255 at the agent's cell now (the largest code).
    Returns:
        ``(rows, cols)``, int64 [...] each.
    """
    n = trail.shape[-1]
    cell = trail.reshape(*trail.shape[:-2], n * n).argmax(dim=-1)
    return cell // n, cell % n


def action_mask(obstacles: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """bool [..., 4]: True for the moves (left, up, right, down) the agent's own map allows.

    A move is refused when its cell lies off the grid or is an obstacle in
    the agent's own ``M_o``; unknown and free cells are allowed. Only the
    agent's own knowledge is read, so a masked policy stays decentralised.

    Args:
        obstacles: uint8 [..., N, N], the agent's ``M_o``.
        rows: int64 [...], the agent's row (:func:`agent_cells`).
        cols: int64 [...], its column.
    """
    n = obstacles.shape[-1]
    flat = obstacles.reshape(-1, n * n)
    r, c = rows.reshape(-1, 1), cols.reshape(-1, 1)
    dr = torch.tensor(MOVE_ROWS, device=rows.device)
    dc = torch.tensor(MOVE_COLS, device=rows.device)
    nr, nc = r + dr, c + dc                                                          # [K, 4]
    inside = (nr >= 0) & (nr < n) & (nc >= 0) & (nc < n)
    index = (nr.clamp(0, n - 1) * n + nc.clamp(0, n - 1))
    blocked = flat.gather(1, index) == CODE_OBSTACLE
    allowed = inside & ~blocked
    # Every free cell of a map has a free 4-neighbour (maps keep one connected
    # component), so no row is all False; guard anyway so a softmax never sees
    # four masked logits.
    allowed |= ~allowed.any(dim=1, keepdim=True)
    return allowed.reshape(*rows.shape, 4)
