"""An omniscient reference for evaluation: agents that know the map and where every target is.

Not a competitor, and never trained against: it shows how many of an
episode's steps any policy spends on *not knowing* where the targets are.
The distance between a method's AS and this reference's is the price of
searching; between this reference and 0 is the price of walking there.

Each step, from the simulator's true state (the map, every target's cell;
targets keep walking, so the plan is remade every step):

1. one breadth-first search per unfound target over the true free cells
   (a Taichi kernel, parallel over environments and targets) gives every
   cell's distance to that target;
2. agents are assigned to targets greedily, nearest (agent, target) pair
   first, each target to one agent while unassigned targets remain; an
   agent left over goes to its nearest unfound target;
3. each agent takes the move to the neighbouring cell nearest its target
   (ties in the action order: left, up, right, down).

A target counts as found when an agent *sees* it (SPEC's sensing), so the
reference's steps are those to bring each target into some agent's view.

This module must not use ``from __future__ import annotations``: Taichi
reads the kernel annotations as objects.
"""

import taichi as ti
import torch

from piloc.sim import kernels as K
from piloc.sim.backend import compiled
from piloc.sim.kernels import MOVE_COLS, MOVE_ROWS

#: Distance of cells a search does not reach (and of found targets' whole field).
UNREACHED = 1 << 20


def _build():
    @ti.kernel
    def distances(pool: ti.types.ndarray(dtype=ti.u8, ndim=3), map_ids: ti.types.ndarray(dtype=ti.i32, ndim=1),
                  targets: ti.types.ndarray(dtype=ti.i32, ndim=3), distance: ti.types.ndarray(dtype=ti.i32, ndim=4),
                  queue: ti.types.ndarray(dtype=ti.i32, ndim=3)):
        """``distance[b, g, r, c]``: steps from (r, c) to target g of environment b over free cells."""
        B, G, N = distance.shape[0], distance.shape[1], distance.shape[2]
        for b, g in ti.ndrange(B, G):
            for r, c in ti.ndrange(N, N):
                distance[b, g, r, c] = UNREACHED
            if targets[b, g, 2] == 0:  # TARGET_FOUND: found targets need no field
                m = map_ids[b]
                start_r, start_c = targets[b, g, 0], targets[b, g, 1]
                distance[b, g, start_r, start_c] = 0
                queue[b, g, 0] = start_r * N + start_c
                head, tail = 0, 1
                while head < tail:
                    cell = queue[b, g, head]
                    head += 1
                    r, c = cell // N, cell % N
                    for move in ti.static(range(4)):
                        nr, nc = r + MOVE_ROWS[move], c + MOVE_COLS[move]
                        if 0 <= nr < N and 0 <= nc < N:
                            if pool[m, nr, nc] != 0 and distance[b, g, nr, nc] == UNREACHED:
                                distance[b, g, nr, nc] = distance[b, g, r, c] + 1
                                queue[b, g, tail] = nr * N + nc
                                tail += 1

    return distances


class OmniscientReference:
    """The reference of the module doc behind the evaluator's :class:`~piloc.eval.policies.Policy` protocol."""

    name = "omniscient"

    def __init__(self):
        self._kernel = compiled("omniscient-distances", (), _build)
        self._scratch: dict[tuple, torch.Tensor] = {}

    def reset(self, env, mask: torch.Tensor) -> None:
        pass

    def _buffer(self, name: str, shape: tuple, device) -> torch.Tensor:
        """Scratch space where the simulator's tensors are (on CUDA the kernel writes it in place)."""
        held = self._scratch.get(name)
        if held is None or tuple(held.shape) != shape or held.device.type != torch.device(device).type:
            self._scratch[name] = torch.empty(shape, dtype=torch.int32, device=device)
        return self._scratch[name]

    def distances(self, sim) -> torch.Tensor:
        """int32 [B, G, N, N]: every cell's distance to each target (``UNREACHED`` for found targets)."""
        B, G, N = sim.batch_size, sim.config.n_targets, sim.config.map_size
        distance = self._buffer("distance", (B, G, N, N), sim.device)
        queue = self._buffer("queue", (B, G, N * N), sim.device)
        map_ids = sim.env_info[:, K.ENV_MAP].contiguous()
        self._kernel(sim.pool, map_ids, sim.targets, distance, queue)
        return distance

    def act(self, observation, env) -> torch.Tensor:
        """int32 [B, U]: each agent's move toward its assigned target."""
        sim = env.sim
        distance = self.distances(sim).to(torch.int64)
        B, G, N = distance.shape[:3]
        cells = sim.positions.to(torch.int64)                                             # [B, U, 2]
        U = cells.shape[1]
        flat = distance.reshape(B, G, N * N)
        here = (cells[..., 0] * N + cells[..., 1])                                        # [B, U]
        to_target = flat.gather(2, here[:, None, :].expand(B, G, U)).transpose(1, 2)       # [B, U, G]
        goal = self._assign(to_target)                                                    # [B, U]
        # The neighbour nearest the goal; off-grid neighbours are never nearer.
        rows = cells[..., 0:1] + torch.tensor(MOVE_ROWS, device=cells.device)             # [B, U, 4]
        cols = cells[..., 1:2] + torch.tensor(MOVE_COLS, device=cells.device)
        inside = (rows >= 0) & (rows < N) & (cols >= 0) & (cols < N)
        neighbour = rows.clamp(0, N - 1) * N + cols.clamp(0, N - 1)
        goal_field = flat.gather(1, goal[..., None].expand(B, U, N * N))                  # [B, U, N*N]
        ahead = goal_field.gather(2, neighbour).masked_fill(~inside, UNREACHED + 1)
        return ahead.argmin(dim=-1).to(torch.int32)  # argmin keeps the first of ties: action order

    @staticmethod
    def _assign(to_target: torch.Tensor) -> torch.Tensor:
        """int64 [B, U] target per agent from distances [B, U, G] (module doc, step 2)."""
        B, U, G = to_target.shape
        goal = to_target.argmin(dim=2)  # leftover agents: their nearest target
        free = to_target.clone()
        for _ in range(min(U, G)):
            best = free.reshape(B, U * G).argmin(dim=1)
            reachable = free.reshape(B, U * G).gather(1, best[:, None]).squeeze(1) < UNREACHED
            agent, target = best // G, best % G
            envs = torch.nonzero(reachable).squeeze(1)
            goal[envs, agent[envs]] = target[envs]
            # The pair is taken: that agent and that target leave the choice.
            free[envs, agent[envs], :] = UNREACHED
            free[envs, :, target[envs]] = UNREACHED
        return goal
