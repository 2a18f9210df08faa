"""The ``reset`` kernel: a new episode in the masked environments (map draw, placement, blank planes).

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    AGENT_COL,
    AGENT_ROW,
    CODE_UNKNOWN,
    END_RUNNING,
    ENV_END,
    ENV_EPISODE,
    ENV_FOUND,
    ENV_LINKS,
    ENV_MAP,
    ENV_SEED,
    ENV_SYNCED,
    ENV_T,
    TARGET_COL,
    TARGET_FOUND,
    TARGET_ROW,
    bytes1,
    bytes3,
    floats1,
    floats3,
    hash4,
    ints1,
    ints2,
    ints3,
    ints4,
    shorts1,
    words1,
)


def build(L):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    U, G, H, N, NN, PLACE, MAP, WORDS, UNKNOWN_WORD = L.U, L.G, L.H, L.N, L.NN, L.PLACE, L.MAP, L.WORDS, L.UNKNOWN_WORD

    @ti.kernel
    def reset(mask: bytes1, map_override: ints1, pool: bytes1, free_cells: ints2, env_info: ints2,
              agent_ints: ints3, agent_floats: floats3, history: ints4, targets: ints3,
              known: bytes1, last_seen: shorts1, pheromone: floats1, pheromone_cells: ints2,
              grid: bytes1, state: bytes1, live_words: ints3, live_flags: bytes3, known_words: words1,
              last_seen_words: words1, pheromone_words: words1, grid_words: words1, state_words: words1):
        n_maps = pool.shape[0] // NN
        for b in range(mask.shape[0]):
            if mask[b] != 0:
                seed = ti.cast(env_info[b, ENV_SEED], ti.u32)
                episode = ti.cast(env_info[b, ENV_EPISODE], ti.u32)
                m = map_override[b]
                if m < 0:
                    m = ti.i32(hash4(seed, episode, ti.u32(0), ti.u32(MAP)) % ti.u32(n_maps))
                env_info[b, ENV_MAP] = m
                env_info[b, ENV_T] = 0
                env_info[b, ENV_FOUND] = 0
                env_info[b, ENV_LINKS] = 0
                env_info[b, ENV_END] = END_RUNNING
                env_info[b, ENV_SYNCED] = 1  # blank maps are all the same
                pheromone_cells[b, 0] = 0
                for plane in range(U + 1):
                    live_words[b, plane, 0] = 0
                    for w in range(live_flags.shape[2]):
                        live_flags[b, plane, w] = ti.u8(0)
                count = free_cells[m, 0]
                # Agents then targets on distinct free cells, drawn without replacement:
                # entity e takes the r-th untaken free cell, r uniform in 0..count-e-1.
                # The free list is in row-major order, so "untaken cells before p" can be
                # counted by comparing cells; p = r + (taken cells at or before p) is found
                # by iterating from p = r (it only grows, at most e + 1 rounds).
                for entity in range(U + G):
                    rank = ti.i32(hash4(seed, episode, ti.u32(0), ti.u32(PLACE) | ti.u32(entity))
                                  % ti.u32(count - entity))
                    pick = rank
                    cell = free_cells[m, 1 + pick]
                    moving = 1
                    while moving:
                        before = 0
                        for other in range(entity):
                            other_cell = 0
                            if other < U:
                                other_cell = agent_ints[b, other, AGENT_ROW] * N + agent_ints[b, other, AGENT_COL]
                            else:
                                other_cell = targets[b, other - U, TARGET_ROW] * N + targets[b, other - U, TARGET_COL]
                            if other_cell <= cell:
                                before += 1
                        moving = 0
                        if rank + before != pick:
                            pick = rank + before
                            cell = free_cells[m, 1 + pick]
                            moving = 1
                    if entity < U:
                        agent_ints[b, entity, AGENT_ROW] = cell // N
                        agent_ints[b, entity, AGENT_COL] = cell % N
                    else:
                        targets[b, entity - U, TARGET_ROW] = cell // N
                        targets[b, entity - U, TARGET_COL] = cell % N
                        targets[b, entity - U, TARGET_FOUND] = 0
                for i in range(U):
                    for j in range(2, 5):
                        agent_ints[b, i, j] = 0
                    for j in range(3):
                        agent_floats[b, i, j] = 0.0
                    for h in range(H):
                        history[b, i, h, 0] = agent_ints[b, i, AGENT_ROW]
                        history[b, i, h, 1] = agent_ints[b, i, AGENT_COL]
                    base = (b * U + i) * NN
                    grid_base = (b * U + i) * 3 * NN
                    if ti.static(WORDS):
                        # Eight bytes a store (the blank planes are constant bytes).
                        for w in range(NN // 8):
                            known_words[base // 8 + w] = ti.i64(0)
                            grid_words[grid_base // 8 + w] = ti.i64(UNKNOWN_WORD)
                            grid_words[(grid_base + NN) // 8 + w] = ti.i64(-1)
                            grid_words[(grid_base + 2 * NN) // 8 + w] = ti.i64(0)
                        for w in range(NN // 4):  # int16: four a word
                            last_seen_words[base // 4 + w] = ti.i64(-1)
                    else:
                        for cell in range(NN):
                            known[base + cell] = ti.u8(0)
                            last_seen[base + cell] = ti.i16(-1)
                            grid[grid_base + cell] = ti.u8(CODE_UNKNOWN)
                            grid[grid_base + NN + cell] = ti.u8(255)
                            grid[grid_base + 2 * NN + cell] = ti.u8(0)
                    grid[grid_base + 2 * NN + agent_ints[b, i, AGENT_ROW] * N + agent_ints[b, i, AGENT_COL]] = ti.u8(255)
                if ti.static(WORDS):
                    for w in range(NN // 8):
                        state_words[b * 4 * NN // 8 + w] = ti.i64(UNKNOWN_WORD)
                        state_words[(b * 4 * NN + NN) // 8 + w] = ti.i64(-1)
                        state_words[(b * 4 * NN + 2 * NN) // 8 + w] = ti.i64(0)
                        state_words[(b * 4 * NN + 3 * NN) // 8 + w] = ti.i64(0)
                    for w in range(NN // 2):  # float32: two a word
                        pheromone_words[b * NN // 2 + w] = ti.i64(0)
                else:
                    for cell in range(NN):
                        pheromone[b * NN + cell] = 0.0
                        state[b * 4 * NN + cell] = ti.u8(CODE_UNKNOWN)
                        state[b * 4 * NN + NN + cell] = ti.u8(255)
                        state[b * 4 * NN + 2 * NN + cell] = ti.u8(0)
                        state[b * 4 * NN + 3 * NN + cell] = ti.u8(0)
                for i in range(U):
                    state[b * 4 * NN + 2 * NN + agent_ints[b, i, AGENT_ROW] * N + agent_ints[b, i, AGENT_COL]] = ti.u8(255)

    return reset
