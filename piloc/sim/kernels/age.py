"""Time marks: aging the mark codes of the live words of every plane.

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import taichi as ti

from piloc.sim.kernels.layout import (  # noqa: F401 - names the kernels read
    ENV_MAP,
    ENV_SYNCED,
)


def build(L):
    """This phase's functions for the layout ``L`` (:func:`piloc.sim.kernels.layout.build`)."""
    U, NN, WORDS, LIVE = L.U, L.NN, L.WORDS, L.LIVE

    @ti.func
    def aged(word):
        """A 64-bit word of eight mark codes, one step older: each code below 250 plus one.

        A byte is >= 250 exactly when its top bit is set and its low seven bits
        are >= 122, i.e. adding 6 to them carries into bit 7 (no carry can
        leave the byte).
        """
        x = ti.cast(word, ti.u64)
        carry = (x & ti.u64(0x7F7F7F7F7F7F7F7F)) + ti.u64(0x0606060606060606)
        saturated = (x & carry & ti.u64(0x8080808080808080)) >> ti.u64(7)
        return ti.cast(x + (saturated ^ ti.u64(0x0101010101010101)), ti.i64)

    @ti.func
    def age_plane(b, plane, m, seeable_cells: ti.template(), live_words: ti.template(), words: ti.template(),
                  bytes_: ti.template(), start):
        """One step older: every mark code below 250 of the plane at byte ``start``
        goes up by one (250 is saturated, 255 never seen). Only the words the
        plane lists as live can hold such a code, so only they are visited
        (cell by cell, the seeable cells, when planes do not split into words)."""
        if ti.static(WORDS):
            # Eight codes per 64-bit word (:func:`aged`).
            for n in range(1, 1 + live_words[b, plane, 0]):
                w = start // 8 + live_words[b, plane, n]
                words[w] = aged(words[w])
        else:
            for n in range(1, 1 + seeable_cells[m, 0]):
                cell = start + seeable_cells[m, n]
                code = bytes_[cell]
                if code < ti.u8(250):
                    bytes_[cell] = code + ti.u8(1)

    @ti.func
    def agent_marks(b, i):
        """Byte offset of agent ``i``'s mark plane (its grid's exploration channel) in ``grid``."""
        return (b * U + i) * 3 * NN + NN

    @ti.func
    def age_marks_env(b, env_info: ti.template(), seeable_cells: ti.template(), live_words: ti.template(),
                      grid: ti.template(), state: ti.template(), grid_words: ti.template(), state_words: ti.template()):
        m = env_info[b, ENV_MAP]
        state_marks = b * 4 * NN + NN  # byte offset of the state's mark plane
        if ti.static(LIVE) and env_info[b, ENV_SYNCED] != 0:
            # All agents' maps are the same, so every mark plane holds the
            # global state's codes (its union): age those once, store them to all.
            for n in range(1, 1 + live_words[b, U, 0]):
                w = live_words[b, U, n]
                word = aged(state_words[state_marks // 8 + w])
                state_words[state_marks // 8 + w] = word
                for i in ti.static(range(U)):
                    grid_words[agent_marks(b, i) // 8 + w] = word
        else:
            for i in ti.static(range(U)):
                age_plane(b, i, m, seeable_cells, live_words, grid_words, grid, agent_marks(b, i))
            age_plane(b, U, m, seeable_cells, live_words, state_words, state, state_marks)

    return aged, age_marks_env
