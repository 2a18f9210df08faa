"""Phase 4 of a step: the map exchange along the links, written into the observation planes.

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    AGENT_COL,
    AGENT_ROW,
    ENV_LINKS,
    ENV_MAP,
    ENV_SYNCED,
    ENV_T,
    occupancy_code,
)


def build(L, aged):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    mark_code, list_live, U, N, NN, REACH, MARKS_ARE_AGES, LIVE = L.mark_code, L.list_live, L.U, L.N, L.NN, L.REACH, L.MARKS_ARE_AGES, L.LIVE

    @ti.func
    def merge_cell(b, cell, t, link, any_link, known: ti.template(), last_seen: ti.template(),
                   grid: ti.template(), state: ti.template(), live_words: ti.template(), live_flags: ti.template()):
        """The map exchange at one cell: each agent takes the max of the known levels and
        last-seen steps of the agents it hears (and, with a general mark table, every mark
        is rewritten)."""
        cell_seen = ti.Vector.zero(ti.i32, U)
        for i in ti.static(range(U)):
            cell_seen[i] = ti.i32(last_seen[(b * U + i) * NN + cell])
        merged_seen = cell_seen
        if any_link:
            # Each agent merges the *pre-exchange* maps of the agents it hears,
            # so read everything before writing anything.
            cell_known = ti.Vector.zero(ti.i32, U)
            for i in ti.static(range(U)):
                cell_known[i] = ti.i32(known[(b * U + i) * NN + cell])
            for i in ti.static(range(U)):
                merged_known = cell_known[i]
                for j in ti.static(range(U)):
                    if ti.static(i != j):
                        if link[i, j]:
                            merged_known = ti.max(merged_known, cell_known[j])
                            merged_seen[i] = ti.max(merged_seen[i], cell_seen[j])
                if merged_known != cell_known[i]:
                    known[(b * U + i) * NN + cell] = ti.u8(merged_known)
                    grid[(b * U + i) * 3 * NN + cell] = occupancy_code(merged_known)
                if merged_seen[i] != cell_seen[i]:
                    last_seen[(b * U + i) * NN + cell] = ti.cast(merged_seen[i], ti.i16)
                    if ti.static(MARKS_ARE_AGES):
                        list_live(b, i, cell, live_words, live_flags)
                        grid[(b * U + i) * 3 * NN + NN + cell] = mark_code(merged_seen[i], t)
        if ti.static(not MARKS_ARE_AGES):
            union_seen = -1
            for i in ti.static(range(U)):
                grid[(b * U + i) * 3 * NN + NN + cell] = mark_code(merged_seen[i], t)
                union_seen = ti.max(union_seen, merged_seen[i])
            state[b * 4 * NN + NN + cell] = mark_code(union_seen, t)

    # Cells in the squares around the agents that sensing may have changed this step.
    VIEW_SQUARE = (2 * REACH + 1) ** 2

    @ti.func
    def merge_observe_env(b, links: ti.template(), agent_ints: ti.template(), env_info: ti.template(),
                          seeable_cells: ti.template(), known: ti.template(), last_seen: ti.template(),
                          grid: ti.template(), state: ti.template(), live_words: ti.template(),
                          live_flags: ti.template()):
        """Map exchange over ``links`` over the map's seeable cells; with a general
        mark table, also every time mark (with the default one they are aged in place).

        When every agent hears every other, all of them end the exchange with the
        same maps (``ENV_SYNCED``). If that held after the last exchange too, their
        maps can differ now only where this step's sensing wrote, inside the view
        squares around the agents, so the exchange visits only those cells: the
        same result as the full pass, which is idempotent and a no-op elsewhere.
        """
        t = env_info[b, ENV_T]
        m = env_info[b, ENV_MAP]
        link = ti.Matrix.zero(ti.i32, U, U)
        any_link, complete, count = 0, 1, 0
        for i in ti.static(range(U)):
            for j in ti.static(range(U)):
                if ti.static(i != j):
                    link[i, j] = ti.select(links[b, i, j] != 0, 1, 0)
                    any_link |= link[i, j]
                    complete &= link[i, j]
                    count += link[i, j]
        env_info[b, ENV_LINKS] = count  # one message per link (CommStrategy.cost's default)
        if any_link or ti.static(not MARKS_ARE_AGES):
            seeable = seeable_cells[m, 0]
            only_views = 0
            if ti.static(MARKS_ARE_AGES):
                if complete and env_info[b, ENV_SYNCED] != 0 and U * VIEW_SQUARE < seeable:
                    only_views = 1
            if only_views:
                for i in ti.static(range(U)):
                    row, col = agent_ints[b, i, AGENT_ROW], agent_ints[b, i, AGENT_COL]
                    for dy in range(-REACH, REACH + 1):
                        r = row + dy
                        if 0 <= r < N:
                            for dx in range(-REACH, REACH + 1):
                                c = col + dx
                                if 0 <= c < N:
                                    merge_cell(b, r * N + c, t, link, any_link, known, last_seen, grid, state,
                                               live_words, live_flags)
            elif ti.static(LIVE) and 8 * live_words[b, U, 0] < seeable:
                # Maps differ only where some agent has looked: the words the
                # global state's mark plane lists.
                for n in range(1, 1 + live_words[b, U, 0]):
                    first = 8 * live_words[b, U, n]
                    for k in range(8):
                        merge_cell(b, first + k, t, link, any_link, known, last_seen, grid, state,
                                   live_words, live_flags)
            else:
                for n in range(1, 1 + seeable):
                    merge_cell(b, seeable_cells[m, n], t, link, any_link, known, last_seen, grid, state,
                               live_words, live_flags)
        if ti.static(U > 1):
            env_info[b, ENV_SYNCED] = complete

    return merge_observe_env
