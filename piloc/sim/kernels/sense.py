"""Phase 3 of a step: sensing (line of sight), targets found, each agent's own map, marks and window.

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    AGENT_COL,
    AGENT_FOUND,
    AGENT_PHEROMONE,
    AGENT_PHEROMONE_BEFORE,
    AGENT_REEXPLORE,
    AGENT_REVEALED,
    AGENT_ROW,
    CODE_FREE,
    CODE_OBSTACLE,
    ENV_FOUND,
    ENV_MAP,
    ENV_T,
    TARGET_COL,
    TARGET_FOUND,
    TARGET_ROW,
)


def build(L):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    blocked_cells, in_sight, list_live, U, G, N, NN, SIDE, HALF, REACH, RATE, MARK_MAX, sight_field, index_field, MARKS_ARE_AGES = L.blocked_cells, L.in_sight, L.list_live, L.U, L.G, L.N, L.NN, L.SIDE, L.HALF, L.REACH, L.RATE, L.MARK_MAX, L.sight_field, L.index_field, L.MARKS_ARE_AGES

    @ti.func
    def sense_env(b, find_targets, pool: ti.template(), env_info: ti.template(), agent_ints: ti.template(), agent_floats: ti.template(),
                  targets: ti.template(), known: ti.template(), last_seen: ti.template(), pheromone: ti.template(), window: ti.template(),
                  grid: ti.template(), state: ti.template(), live_words: ti.template(), live_flags: ti.template()):
        m = env_info[b, ENV_MAP]
        t = env_info[b, ENV_T]
        for i in range(U):  # not unrolled: one copy of the sensing code compiles much faster
            row, col = agent_ints[b, i, AGENT_ROW], agent_ints[b, i, AGENT_COL]
            base = (b * U + i) * NN
            grid_base = (b * U + i) * 3 * NN
            revealed = 0
            reexplore = ti.f32(0.0)
            blocked = blocked_cells(pool, m, row, col)
            for k in range(sight_field.shape[0]):
                if in_sight(pool, m, row, col, k, blocked):
                    cell = (row + sight_field[k, 1]) * N + col + sight_field[k, 2]
                    free = pool[m * NN + cell] != 0
                    if known[base + cell] == 0:
                        # New to this agent. A cell it knew is already in its map
                        # and in the union, so only new cells are written.
                        level, code = 2, ti.u8(CODE_OBSTACLE)
                        if free:
                            level, code = 1, ti.u8(CODE_FREE)
                            revealed += 1
                        known[base + cell] = ti.u8(level)
                        grid[grid_base + cell] = code
                        state[b * 4 * NN + cell] = code
                    if free:
                        seen = ti.i32(last_seen[base + cell])
                        mark = ti.f32(MARK_MAX)
                        if seen >= 0:
                            mark = ti.min(ti.f32(MARK_MAX), ti.f32(RATE) * ti.f32(t - seen))
                        reexplore += ti.f32(1.0) + mark / ti.f32(MARK_MAX)
                    last_seen[base + cell] = ti.cast(t, ti.i16)
                    if ti.static(MARKS_ARE_AGES):
                        # Seen now: age 0 for the agent and for the union (module doc).
                        list_live(b, i, cell, live_words, live_flags)
                        list_live(b, U, cell, live_words, live_flags)
                        grid[grid_base + NN + cell] = ti.u8(0)
                        state[b * 4 * NN + NN + cell] = ti.u8(0)
            agent_ints[b, i, AGENT_REVEALED] = revealed
            agent_floats[b, i, AGENT_REEXPLORE] = reexplore
            found = 0
            if find_targets:
                for g in range(G):
                    if targets[b, g, TARGET_FOUND] != 1:
                        dy = targets[b, g, TARGET_ROW] - row
                        dx = targets[b, g, TARGET_COL] - col
                        if -REACH <= dy <= REACH and -REACH <= dx <= REACH:
                            k = index_field[dy + REACH, dx + REACH]
                            # Two ifs, not `k >= 0 and in_sight(...)`: Taichi's `and`
                            # evaluates both sides, and in_sight(k = -1) reads the row
                            # before its tables (out of bounds; TI_DEBUG=1 catches it).
                            if k >= 0:
                                if in_sight(pool, m, row, col, k, blocked):
                                    found += 1
                                    targets[b, g, TARGET_FOUND] = 2
            agent_ints[b, i, AGENT_FOUND] = found
            total = ti.f32(0.0)
            for wy in range(SIDE):
                for wx in range(SIDE):
                    y, x = row + wy - HALF, col + wx - HALF
                    value = ti.f32(0.0)
                    if 0 <= y < N and 0 <= x < N:
                        value = pheromone[b * NN + y * N + x]
                    window[b, i, wy, wx] = value
                    total += value
            agent_floats[b, i, AGENT_PHEROMONE_BEFORE] = agent_floats[b, i, AGENT_PHEROMONE]
            agent_floats[b, i, AGENT_PHEROMONE] = total
        if find_targets:
            found = 0
            for g in range(G):
                if targets[b, g, TARGET_FOUND] == 2:
                    targets[b, g, TARGET_FOUND] = 1
                if targets[b, g, TARGET_FOUND] == 1:
                    found += 1
            env_info[b, ENV_FOUND] = found  # targets found so far

    return sense_env
