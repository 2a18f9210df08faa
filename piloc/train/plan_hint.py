"""The plan hint: the first move of a shortest path on the agent's own map (``plan_hint=true``).

An option of the egocentric actor (:mod:`piloc.train.egocentric`). The
learned policy's failures are mostly parts of the map that its team never
saw, behind openings a cell or two wide: the coarse view shows that the
unknown is there, but not the way through the maze to it, and a
convolutional network does not plan paths. This module hands the actor
that one piece of planning as a four-way one-hot input, computed from the
agent's own observation only (execution stays decentralised):

* a breadth-first search from the agent's cell over the cells its obstacle
  map ``M_o`` knows to be free, 4-connected, neighbours in the action order
  (left, up, right, down), first in first out;
* the **goal** is the nearest *frontier* (a known-free cell with an on-grid
  4-neighbour that is unknown); when the map has none left, the reachable
  known-free cell with the largest time-mark code in ``M_e`` (the stalest;
  saturated codes tie), the nearest among ties. The agent's own cell is
  never a goal. This is the goal rule of SPEC's hybrid mechanism and of the
  Frontier baseline (:mod:`piloc.sim.search`), without their memory of a
  goal between steps or their claims between agents;
* the hint is the first move of the BFS-tree path to the goal, one-hot
  float32 ``[4]``; all zeros when no cell but the agent's own is reachable.

``plan_hint_source=frontier-goal`` replaces this search by the Frontier
planner's next move, with its goal memory and claims (:mod:`piloc.env.goal_hint`).

The network decides what to do with it: follow it, or not (towards a
teammate's unexplored side, away from the pheromone). Results do not depend
on the thread count: each sample's search is serial and its order fixed.
"""

# No `from __future__ import annotations`: Taichi reads the kernels' annotations as types.
import taichi as ti
import torch

from piloc.sim.backend import start_taichi
from piloc.sim.kernels import CODE_FREE
from piloc.train.view_kernels import COL_STEP, MARK_CODE_MAX, ROW_STEP, borders_unknown

N_MOVES = 4
UNVISITED = -1
START = N_MOVES  # the start cell's entry in the first-move table

u8s = ti.types.ndarray(dtype=ti.u8, ndim=1)
i8s = ti.types.ndarray(dtype=ti.i8, ndim=1)
i32s = ti.types.ndarray(dtype=ti.i32, ndim=1)
i32s2 = ti.types.ndarray(dtype=ti.i32, ndim=2)
f32s = ti.types.ndarray(dtype=ti.f32, ndim=1)


def hint_kernel(n: int):
    """The plan-hint kernel for maps of side ``n``, compiled once per process and side."""
    from piloc.sim import backend

    if not backend.taichi_started():  # a model used without a simulator (tests, tools)
        start_taichi("cpu")
    return backend.compiled("plan hint", (n,), lambda: _build(n))


def _build(n: int):
    nn = n * n

    @ti.kernel
    def plan_hints(grid: u8s, cells: i32s2, queue: i32s, first: i8s, hint: f32s):
        """grid [K*3*N*N] codes, cells [K, 2], scratch queue [K*N*N], first [K*N*N] (all -1) -> hint [K*4]."""
        for k in range(cells.shape[0]):
            base = k * 3 * nn
            scratch = k * nn
            start = cells[k, 0] * n + cells[k, 1]
            first[scratch + start] = ti.cast(START, ti.i8)
            queue[scratch] = start
            head = 0
            tail = 1
            frontier_move = -1
            stalest_move = -1
            stalest_code = -1
            while head < tail and frontier_move < 0:
                cell = queue[scratch + head]
                head += 1
                row, col = cell // n, cell % n
                move = ti.cast(first[scratch + cell], ti.i32)
                if cell != start:
                    if borders_unknown(grid, base, row, col, n):  # BFS visits known-free cells only
                        frontier_move = move
                    else:
                        code = ti.cast(grid[base + nn + cell], ti.i32)
                        # Strictly larger: the nearest (first in BFS order) of equally stale cells.
                        if code <= MARK_CODE_MAX and code > stalest_code:
                            stalest_code = code
                            stalest_move = move
                if frontier_move < 0:
                    for d in ti.static(range(N_MOVES)):
                        r, c = row + ROW_STEP[d], col + COL_STEP[d]
                        if 0 <= r < n and 0 <= c < n:
                            neighbour = r * n + c
                            if first[scratch + neighbour] == UNVISITED and grid[base + neighbour] == CODE_FREE:
                                first[scratch + neighbour] = ti.cast(ti.select(cell == start, d, move), ti.i8)
                                queue[scratch + tail] = neighbour
                                tail += 1
            chosen = frontier_move if frontier_move >= 0 else stalest_move
            for d in ti.static(range(N_MOVES)):
                hint[k * N_MOVES + d] = ti.select(chosen == d, 1.0, 0.0)

    return plan_hints


def plan_hints(grid: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """The plan hint of every agent-sample.

    Args:
        grid: uint8 [K, 3, N, N], each sample's observation maps (``M_o`` codes in
            channel 0, ``M_e`` codes in channel 1).
        cells: int32 [K, 2], the (row, col) of each sample's agent.
    Returns:
        float32 [K, 4]: one-hot first move (left, up, right, down) towards the
        goal of the module doc, or zeros when there is none.
    """
    k, _, n, _ = grid.shape
    kernel = hint_kernel(n)
    queue = torch.empty(k * n * n, dtype=torch.int32, device=grid.device)
    first = torch.full((k * n * n,), UNVISITED, dtype=torch.int8, device=grid.device)
    hint = torch.empty((k, N_MOVES), dtype=torch.float32, device=grid.device)
    kernel(grid.contiguous().view(-1), cells.contiguous(), queue, first, hint.view(-1))
    return hint
