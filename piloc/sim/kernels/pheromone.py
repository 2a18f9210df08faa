"""The pheromone field's evaporation over its listed cells, and its state codes.

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    AGENT_COL,
    AGENT_ROW,
)


def build(L):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    U, N, NN, EVAPORATION, PHEROMONE_MAX, SHOW_PHEROMONE = L.U, L.N, L.NN, L.EVAPORATION, L.PHEROMONE_MAX, L.SHOW_PHEROMONE

    @ti.func
    def pheromone_code(value) -> ti.i32:
        """The state channel's byte for a pheromone value (never negative, so truncation is the floor)."""
        level = ti.min(value, ti.f32(PHEROMONE_MAX))
        return ti.i32(level / ti.f32(PHEROMONE_MAX) * ti.f32(255.0) + ti.f32(0.5))

    @ti.func
    def evaporate_env(b, agent_ints: ti.template(), pheromone: ti.template(), pheromone_cells: ti.template(),
                      state: ti.template()):
        """Evaporation over the env's scented cells (the rest are 0 and stay 0), dropping
        any that reach 0, and the field's state channel for each.

        A cell's state byte holds the code of its value after the last evaporation,
        unless an agent deposited there since (this step's move), so the byte is
        written only where an agent stands or the code changes: most codes change
        only every few steps, and the state lines need not be touched otherwise.
        """
        here = ti.Vector.zero(ti.i32, U)
        for i in ti.static(range(U)):
            here[i] = agent_ints[b, i, AGENT_ROW] * N + agent_ints[b, i, AGENT_COL]
        kept = 0
        for n in range(pheromone_cells[b, 0]):
            cell = pheromone_cells[b, 1 + n]
            before = pheromone[b * NN + cell]
            value = before * ti.f32(EVAPORATION)
            pheromone[b * NN + cell] = value
            if ti.static(SHOW_PHEROMONE):
                code = pheromone_code(value)
                stale = code != pheromone_code(before)
                for i in ti.static(range(U)):
                    stale |= cell == here[i]
                if stale:
                    state[b * 4 * NN + 3 * NN + cell] = ti.u8(code)
            if value != 0.0:
                if kept != n:
                    pheromone_cells[b, 1 + kept] = cell
                kept += 1
        pheromone_cells[b, 0] = kept

    return evaporate_env
