"""The ``wall-guard`` fallback planner: never walk into a wall you know about."""

from __future__ import annotations

import torch

from piloc.hookspecs import hookimpl
from piloc.plugin_api import FallbackPlanner, Registration

# Row and column change of the actions 0 left, 1 up, 2 right, 3 down.
MOVES = torch.tensor([[0, -1], [-1, 0], [0, 1], [1, 0]], dtype=torch.int32)
OBSTACLE = 2  # in sim.known: 0 unknown, 1 free, 2 obstacle


class WallGuard(FallbackPlanner):
    """Replaces a move into a known obstacle, or off the grid, by the next allowed move clockwise."""

    def __init__(self, sim):
        self.sim = sim
        self.moves = MOVES.to(sim.device)
        self.turns = torch.arange(4, device=sim.device)
        self.replaced = torch.zeros((sim.batch_size, sim.config.n_agents), dtype=torch.bool, device=sim.device)

    def override(self, actions: torch.Tensor) -> torch.Tensor:
        n = self.sim.config.map_size
        cells = self.sim.positions[:, :, None, :] + self.moves  # int32 [B, U, 4, 2]: where each move leads
        on_grid = ((cells >= 0) & (cells < n)).all(dim=-1)  # bool [B, U, 4]
        index = (cells[..., 0].clamp(0, n - 1) * n + cells[..., 1].clamp(0, n - 1)).long()
        known = self.sim.known.flatten(2)  # uint8 [B, U, N * N], each agent's own map
        allowed = on_grid & (known.gather(2, index) != OBSTACLE)  # bool [B, U, 4]
        # The chosen move first, then the next ones clockwise; keep the choice when none is allowed.
        order = (actions[..., None].long() + self.turns) % 4  # [B, U, 4]
        ok = allowed.gather(2, order)
        first = ok.to(torch.int8).argmax(dim=2, keepdim=True)  # the first allowed one in that order
        chosen = torch.where(ok.any(dim=2), order.gather(2, first).squeeze(2), actions.long())
        self.replaced = chosen != actions
        return chosen.to(torch.int32)

    def reset(self, mask: torch.Tensor) -> None:
        self.replaced[mask.bool()] = False

    def active(self) -> torch.Tensor:
        return self.replaced


@hookimpl
def piloc_fallback_planners():
    return [Registration("wall-guard", lambda params, context: WallGuard(context.sim),
                         description="replace moves into known walls")]
