"""Taichi kernels that cut the egocentric model's views (:mod:`piloc.train.egocentric`).

The views are a few thousand floats per agent-sample, made from maps of
N x N bytes; built from torch ops they need whole-map float planes,
integral images and gathers, which cost more than the network's forward
pass on a CPU. These kernels read the observation's uint8 codes once and
write each view element directly, parallel over samples and rows.

Channels (the module doc of :mod:`piloc.train.egocentric` says why):

* actor local view, per cell: free, obstacle (off the grid counts as one),
  staleness (``M_e`` code / 250 on seen free cells), own trail (code / 255),
  and, with a pheromone window, the window's value / P_max in the centre;
* actor coarse view, per block: the means of free, obstacle and staleness;
* with ``frontier`` (``train.network.egocentric.frontier_channel``), one more
  channel in each actor view: 1 on *frontier* cells (known free, with an
  on-grid 4-neighbour that is unknown: the goal cells of the plan hint and of
  the Frontier baseline) in the local view, and on the blocks that hold at
  least one such cell in the coarse view (a maximum, not a mean: a doorway
  one cell wide must not fade into its block);
* critic local view: free, obstacle, staleness of the union map, agents'
  cells, pheromone (state code / 255), own trail;
* critic coarse view: block means of the same first five.

Sums run in a fixed order, so results are the same for any thread count.
"""

# No `from __future__ import annotations`: Taichi reads the kernels' annotations as types.
import taichi as ti
import torch

from piloc.sim.backend import start_taichi
from piloc.sim.kernels import CODE_FREE, CODE_OBSTACLE, CODE_UNKNOWN

MARK_CODE_MAX = 250
#: Row and column steps of the actions left, up, right, down.
ROW_STEP = (0, -1, 0, 1)
COL_STEP = (-1, 0, 1, 0)

u8s = ti.types.ndarray(dtype=ti.u8, ndim=1)
i32s2 = ti.types.ndarray(dtype=ti.i32, ndim=2)
f32s = ti.types.ndarray(dtype=ti.f32, ndim=1)


@ti.func
def borders_unknown(grid: ti.template(), base, row, col, n: ti.template()) -> ti.i32:
    """1 when an on-grid 4-neighbour of (row, col) is unknown in the N x N map of codes at ``grid[base:]``.

    The frontier rule of the plan hint, the frontier channel and the Frontier
    baseline (a frontier cell is also known free; the callers check that).
    """
    found = 0
    for d in ti.static(range(4)):
        r, c = row + ROW_STEP[d], col + COL_STEP[d]
        if 0 <= r < n and 0 <= c < n:
            if grid[base + r * n + c] == CODE_UNKNOWN:
                found = 1
    return found


def view_kernels(n: int, radius: int, window: int, block: int, agents: int, pheromone_side: int,
                 pheromone_scale: float, frontier: bool = False):
    """The two view kernels for one shape, compiled once per process and shape.

    Args:
        n: map side N.
        radius: local view radius (side S = 2 * radius + 1).
        window: coarse view side in blocks.
        block: block side in cells.
        agents: U (the critic's views read environment ``k // U``).
        pheromone_side: the pheromone window side l, 0 for none.
        pheromone_scale: P_max.
        frontier: add the frontier channel to the actor's views.
    """
    from piloc.sim import backend

    key = (n, radius, window, block, agents, pheromone_side, float(pheromone_scale), bool(frontier))
    if not backend.taichi_started():  # a model used without a simulator (tests, tools)
        start_taichi("cpu")
    return backend.compiled("egocentric views", key, lambda: _build(*key))


def _build(n: int, radius: int, window: int, block: int, agents: int, pheromone_side: int, pheromone_scale: float,
           frontier: bool):
    side = 2 * radius + 1
    nn = n * n
    half_w = window // 2
    shift = block // 2
    local_channels, coarse_channels = actor_channels(pheromone_side > 0, frontier)
    frontier_channel = local_channels - 1  # its index in the local view, when there is one
    ph_lo = radius - pheromone_side // 2  # view index of the window's first row/col (may be negative)
    inv_block = 1.0 / (block * block)
    inv_ph = 1.0 / pheromone_scale

    @ti.func
    def planes(obstacle_code, mark_code):
        """free, obstacle, staleness of one cell's codes."""
        free = 0.0
        obstacle = 0.0
        stale = 0.0
        if obstacle_code == CODE_FREE:
            free = 1.0
            if mark_code <= MARK_CODE_MAX:
                stale = ti.cast(mark_code, ti.f32) * (1.0 / MARK_CODE_MAX)
        elif obstacle_code == CODE_OBSTACLE:
            obstacle = 1.0
        return free, obstacle, stale

    @ti.func
    def on_grid(top, left):
        """The on-grid rows [r0, r1) and columns [c0, c1) of the block whose top-left cell is (top, left).

        Most of a coarse window lies off the map (31 blocks of 4 cells span 124
        cells around an agent on a 60-cell map): its blocks skip the cell loop.
        """
        r0, r1 = ti.max(top, 0), ti.min(top + block, n)
        c0, c1 = ti.max(left, 0), ti.min(left + block, n)
        return r0, ti.max(r1, r0), c0, ti.max(c1, c0)

    @ti.func
    def off_grid_cells(r0, r1, c0, c1) -> ti.f32:
        """Cells of a block off the grid: they count as obstacles.

        Added first, before the on-grid cells' obstacle flags: every term is a
        whole number, so the float sum is exact in any order, and the other
        channels still add their on-grid cells in row-major order.
        """
        return ti.cast(block * block - (r1 - r0) * (c1 - c0), ti.f32)

    @ti.func
    def is_frontier(grid: ti.template(), base, row, col) -> ti.f32:
        """1.0 when the on-grid cell (row, col) is known free and an on-grid 4-neighbour is unknown."""
        found = 0.0
        if grid[base + row * n + col] == CODE_FREE:
            found = ti.cast(borders_unknown(grid, base, row, col, n), ti.f32)
        return found

    @ti.kernel
    def actor_views(grid: u8s, cells: i32s2, pheromone: f32s, local: f32s, coarse: f32s):
        """grid [K*3*N*N] codes, cells [K, 2], pheromone [K*l*l] -> local [K*S*S*C], coarse [K*W*W*C']."""
        samples = cells.shape[0]
        for k, i in ti.ndrange(samples, side):
            base = k * 3 * nn
            row = cells[k, 0] - radius + i
            for j in range(side):
                col = cells[k, 1] - radius + j
                out = ((k * side + i) * side + j) * local_channels
                free, obstacle, stale, trail, edge = 0.0, 1.0, 0.0, 0.0, 0.0
                if 0 <= row < n and 0 <= col < n:
                    cell = row * n + col
                    free, obstacle, stale = planes(grid[base + cell], grid[base + nn + cell])
                    trail = ti.cast(grid[base + 2 * nn + cell], ti.f32) * (1.0 / 255.0)
                    if ti.static(frontier):
                        edge = is_frontier(grid, base, row, col)
                local[out + 0] = free
                local[out + 1] = obstacle
                local[out + 2] = stale
                local[out + 3] = trail
                if ti.static(pheromone_side > 0):
                    pi, pj = i - ph_lo, j - ph_lo
                    scent = 0.0
                    if 0 <= pi < pheromone_side and 0 <= pj < pheromone_side:
                        scent = pheromone[(k * pheromone_side + pi) * pheromone_side + pj] * inv_ph
                    local[out + 4] = scent
                if ti.static(frontier):
                    local[out + frontier_channel] = edge
        for k, bi in ti.ndrange(samples, window):
            base = k * 3 * nn
            top = cells[k, 0] + block * (bi - half_w) - shift
            for bj in range(window):
                left = cells[k, 1] + block * (bj - half_w) - shift
                r0, r1, c0, c1 = on_grid(top, left)
                free, stale, edge = 0.0, 0.0, 0.0
                obstacle = off_grid_cells(r0, r1, c0, c1)
                for row in range(r0, r1):
                    for col in range(c0, c1):
                        cell = row * n + col
                        f, o, s = planes(grid[base + cell], grid[base + nn + cell])
                        free += f
                        obstacle += o
                        stale += s
                        if ti.static(frontier):
                            edge = ti.max(edge, is_frontier(grid, base, row, col))
                out = ((k * window + bi) * window + bj) * coarse_channels
                coarse[out + 0] = free * inv_block
                coarse[out + 1] = obstacle * inv_block
                coarse[out + 2] = stale * inv_block
                if ti.static(frontier):
                    coarse[out + 3] = edge

    @ti.kernel
    def state_views(state: u8s, grid: u8s, cells: i32s2, local: f32s, coarse: f32s):
        """state [E*4*N*N], grid [K*3*N*N], cells [K, 2] (K = E*U) -> local [K*S*S*6], coarse [K*W*W*5]."""
        samples = cells.shape[0]
        for k, i in ti.ndrange(samples, side):
            base = (k // agents) * 4 * nn
            own = k * 3 * nn + 2 * nn
            row = cells[k, 0] - radius + i
            for j in range(side):
                col = cells[k, 1] - radius + j
                out = ((k * side + i) * side + j) * 6
                free, obstacle, stale, occupied, scent, trail = 0.0, 1.0, 0.0, 0.0, 0.0, 0.0
                if 0 <= row < n and 0 <= col < n:
                    cell = row * n + col
                    free, obstacle, stale = planes(state[base + cell], state[base + nn + cell])
                    occupied = 1.0 if state[base + 2 * nn + cell] == 255 else 0.0
                    scent = ti.cast(state[base + 3 * nn + cell], ti.f32) * (1.0 / 255.0)
                    trail = ti.cast(grid[own + cell], ti.f32) * (1.0 / 255.0)
                local[out + 0] = free
                local[out + 1] = obstacle
                local[out + 2] = stale
                local[out + 3] = occupied
                local[out + 4] = scent
                local[out + 5] = trail
        for k, bi in ti.ndrange(samples, window):
            base = (k // agents) * 4 * nn
            top = cells[k, 0] + block * (bi - half_w) - shift
            for bj in range(window):
                left = cells[k, 1] + block * (bj - half_w) - shift
                r0, r1, c0, c1 = on_grid(top, left)
                free, stale, occupied, scent = 0.0, 0.0, 0.0, 0.0
                obstacle = off_grid_cells(r0, r1, c0, c1)
                for row in range(r0, r1):
                    for col in range(c0, c1):
                        cell = row * n + col
                        f, o, s = planes(state[base + cell], state[base + nn + cell])
                        free += f
                        obstacle += o
                        stale += s
                        occupied += 1.0 if state[base + 2 * nn + cell] == 255 else 0.0
                        scent += ti.cast(state[base + 3 * nn + cell], ti.f32) * (1.0 / 255.0)
                out = ((k * window + bi) * window + bj) * 5
                coarse[out + 0] = free * inv_block
                coarse[out + 1] = obstacle * inv_block
                coarse[out + 2] = stale * inv_block
                coarse[out + 3] = occupied * inv_block
                coarse[out + 4] = scent * inv_block

    return actor_views, state_views, local_channels, coarse_channels


def actor_channels(pheromone: bool, frontier: bool) -> tuple[int, int]:
    """Channels of the actor's local and coarse views: (4 or 5 with the pheromone window, +1 with the frontier; 3, +1)."""
    return 4 + int(pheromone) + int(frontier), 3 + int(frontier)


def actor_views(grid: torch.Tensor, cells: torch.Tensor, pheromone, radius: int, window: int,
                block: int, pheromone_scale: float, frontier: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The actor's local and coarse views.

    Args:
        grid: uint8 [K, 3, N, N]; cells: int32 [K, 2] (row, col) of each agent;
        pheromone: float32 [K, l, l] or None; frontier: add the frontier channels.
    Returns:
        ``local`` float32 [K, S, S, C] (C = 5 with a pheromone window, else 4; one
        more with ``frontier``, last) and ``coarse`` float32 [K, W, W, C'] (C' = 3,
        4 with ``frontier``).
    """
    k, _, n, _ = grid.shape
    side = 2 * radius + 1
    l = 0 if pheromone is None else pheromone.shape[-1]
    kernel, _, channels, coarse_channels = view_kernels(n, radius, window, block, 1, l, pheromone_scale, frontier)
    # The outputs live where the inputs do: on Taichi's CUDA backend the kernels read
    # and write torch's CUDA tensors in place.
    local = torch.empty((k, side, side, channels), dtype=torch.float32, device=grid.device)
    coarse = torch.empty((k, window, window, coarse_channels), dtype=torch.float32, device=grid.device)
    scent = torch.zeros(1, device=grid.device) if pheromone is None else pheromone.contiguous().view(-1)
    kernel(grid.contiguous().view(-1), cells.contiguous(), scent, local.view(-1), coarse.view(-1))
    return local, coarse


def state_views(state: torch.Tensor, grid: torch.Tensor, cells: torch.Tensor, radius: int, window: int,
                block: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The critic's local and coarse views of the global state around each agent.

    Args:
        state: uint8 [E, 4, N, N]; grid: uint8 [E, U, 3, N, N] (for each agent's
            own trail); cells: int32 [E * U, 2].
    Returns:
        ``local`` float32 [E * U, S, S, 6] and ``coarse`` float32 [E * U, W, W, 5].
    """
    e, u, _, n, _ = grid.shape
    side = 2 * radius + 1
    _, kernel, _, _ = view_kernels(n, radius, window, block, u, 0, 1.0)
    local = torch.empty((e * u, side, side, 6), dtype=torch.float32, device=grid.device)
    coarse = torch.empty((e * u, window, window, 5), dtype=torch.float32, device=grid.device)
    kernel(state.contiguous().view(-1), grid.contiguous().view(-1), cells.contiguous(), local.view(-1), coarse.view(-1))
    return local, coarse
