"""Phases 1-2 of a step: agent moves, the targets' random walk, trails and the pheromone deposit.

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    AGENT_COL,
    AGENT_COLLIDED,
    AGENT_ROW,
    ENV_EPISODE,
    ENV_MAP,
    ENV_SEED,
    ENV_T,
    MOVE_COLS,
    MOVE_ROWS,
    TARGET_COL,
    TARGET_FOUND,
    TARGET_ROW,
    TRAIL_CODES,
    hash4,
)


def build(L):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    is_free, U, G, H, N, NN, PHEROMONE_MAX, WALK = L.is_free, L.U, L.G, L.H, L.N, L.NN, L.PHEROMONE_MAX, L.WALK

    @ti.func
    def move_env(b, actions: ti.template(), pool: ti.template(), env_info: ti.template(), agent_ints: ti.template(), history: ti.template(), targets: ti.template(),
                 pheromone: ti.template(), pheromone_cells: ti.template(), grid: ti.template(), state: ti.template()):
        m = env_info[b, ENV_MAP]
        seed = ti.cast(env_info[b, ENV_SEED], ti.u32)
        episode = ti.cast(env_info[b, ENV_EPISODE], ti.u32)
        t_next = env_info[b, ENV_T] + 1
        # Clear every old trail and agent cell before writing any new one: agents may share cells.
        for i in ti.static(range(U)):
            for age in ti.static(range(3)):
                trail = (b * U + i) * 3 * NN + 2 * NN + history[b, i, age, 0] * N + history[b, i, age, 1]
                grid[trail] = ti.u8(0)
            state[b * 4 * NN + 2 * NN + agent_ints[b, i, AGENT_ROW] * N + agent_ints[b, i, AGENT_COL]] = ti.u8(0)
        for i in ti.static(range(U)):
            a = actions[b, i]
            # (Taichi comparisons yield -1 for true, so no arithmetic on them.)
            dy, dx = 0, 0
            if a == 0:
                dx = -1
            elif a == 1:
                dy = -1
            elif a == 2:
                dx = 1
            else:
                dy = 1
            row = agent_ints[b, i, AGENT_ROW] + dy
            col = agent_ints[b, i, AGENT_COL] + dx
            if is_free(pool, m, row, col):
                agent_ints[b, i, AGENT_ROW] = row
                agent_ints[b, i, AGENT_COL] = col
                agent_ints[b, i, AGENT_COLLIDED] = 0
            else:
                agent_ints[b, i, AGENT_COLLIDED] = 1
        for g in range(G):
            if targets[b, g, TARGET_FOUND] == 0:
                row, col = targets[b, g, TARGET_ROW], targets[b, g, TARGET_COL]
                options = 0
                for d in ti.static(range(4)):
                    options += is_free(pool, m, row + MOVE_ROWS[d], col + MOVE_COLS[d])
                if options > 0:
                    draw = hash4(seed, episode, ti.u32(t_next), ti.u32(WALK) | ti.u32(g))
                    choice = ti.i32(draw % ti.u32(options))
                    for d in ti.static(range(4)):
                        if is_free(pool, m, row + MOVE_ROWS[d], col + MOVE_COLS[d]):
                            if choice == 0:
                                targets[b, g, TARGET_ROW] = row + MOVE_ROWS[d]
                                targets[b, g, TARGET_COL] = col + MOVE_COLS[d]
                            choice -= 1
        for i in ti.static(range(U)):
            for s in ti.static(range(H - 1)):
                history[b, i, H - 1 - s, 0] = history[b, i, H - 2 - s, 0]
                history[b, i, H - 1 - s, 1] = history[b, i, H - 2 - s, 1]
            history[b, i, 0, 0] = agent_ints[b, i, AGENT_ROW]
            history[b, i, 0, 1] = agent_ints[b, i, AGENT_COL]
        for i in ti.static(range(U)):
            # Oldest first, so the newest code wins where positions coincide.
            for age in ti.static((2, 1, 0)):
                trail = (b * U + i) * 3 * NN + 2 * NN + history[b, i, age, 0] * N + history[b, i, age, 1]
                grid[trail] = ti.u8(TRAIL_CODES[age])
            state[b * 4 * NN + 2 * NN + agent_ints[b, i, AGENT_ROW] * N + agent_ints[b, i, AGENT_COL]] = ti.u8(255)
        env_info[b, ENV_T] = t_next
        # Deposit and clip; evaporation happens in the sensing phase (module doc).
        for i in ti.static(range(U)):
            row, col = agent_ints[b, i, AGENT_ROW], agent_ints[b, i, AGENT_COL]
            first, count = 1, 0
            for j in ti.static(range(U)):
                if agent_ints[b, j, AGENT_ROW] == row and agent_ints[b, j, AGENT_COL] == col:
                    count += 1
                    if ti.static(j < i):
                        first = 0
            if first:
                cell = row * N + col
                before = pheromone[b * NN + cell]
                if before == 0.0:
                    # A cell's first scent: list it, so that evaporation visits it.
                    listed = pheromone_cells[b, 0]
                    pheromone_cells[b, 1 + listed] = cell
                    pheromone_cells[b, 0] = listed + 1
                pheromone[b * NN + cell] = ti.min(before + ti.f32(count), ti.f32(PHEROMONE_MAX))

    return move_env
