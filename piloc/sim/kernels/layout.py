"""The kernels' shared layout: packed-column constants, array types, and the per-shape constants,
lookup tables and helper functions every phase reads (:func:`build`).

This module must not use ``from __future__ import annotations``: Taichi reads
the annotations of its functions as types.
"""

import types

import numpy as np
import taichi as ti

from piloc.sim import hashing
from piloc.sim.backend import constant_field

# Column indices of the packed layouts.
ENV_MAP, ENV_SEED, ENV_EPISODE, ENV_T, ENV_SYNCED, ENV_FOUND, ENV_LINKS, ENV_END = range(8)
# ENV_END codes: how the last step left the episode.
END_RUNNING, END_TERMINATED, END_TRUNCATED = 0, 1, 2
AGENT_ROW, AGENT_COL, AGENT_COLLIDED, AGENT_REVEALED, AGENT_FOUND = range(5)
AGENT_REEXPLORE, AGENT_PHEROMONE, AGENT_PHEROMONE_BEFORE = range(3)
TARGET_ROW, TARGET_COL, TARGET_FOUND = range(3)

# Phase bits of the ``step`` kernel.
PHASE_MOVE, PHASE_RANGE_LINKS, PHASE_SENSE, PHASE_STEPPING, PHASE_FUSED_REWARD = 1, 2, 4, 8, 16

# Action deltas in the paper's order: left, up, right, down.
MOVE_ROWS = (0, -1, 0, 1)
MOVE_COLS = (-1, 0, 1, 0)

# Observation byte codes (the reference's OCCUPANCY_CODE, HISTORY_CODES).
CODE_FREE, CODE_UNKNOWN, CODE_OBSTACLE = 0, 127, 255
TRAIL_CODES = (255, 170, 85)

ints1 = ti.types.ndarray(dtype=ti.i32, ndim=1)
shorts1 = ti.types.ndarray(dtype=ti.i16, ndim=1)
ints2 = ti.types.ndarray(dtype=ti.i32, ndim=2)
ints3 = ti.types.ndarray(dtype=ti.i32, ndim=3)
ints4 = ti.types.ndarray(dtype=ti.i32, ndim=4)
bytes1 = ti.types.ndarray(dtype=ti.u8, ndim=1)
bytes3 = ti.types.ndarray(dtype=ti.u8, ndim=3)
floats1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
words1 = ti.types.ndarray(dtype=ti.i64, ndim=1)
floats2 = ti.types.ndarray(dtype=ti.f32, ndim=2)
floats3 = ti.types.ndarray(dtype=ti.f32, ndim=3)
floats4 = ti.types.ndarray(dtype=ti.f32, ndim=4)


@ti.func
def mix32(x: ti.u32) -> ti.u32:
    x ^= x >> 16
    x *= ti.u32(0x7FEB352D)
    x ^= x >> 15
    x *= ti.u32(0x846CA68B)
    x ^= x >> 16
    return x


@ti.func
def hash4(a: ti.u32, b: ti.u32, c: ti.u32, d: ti.u32) -> ti.u32:
    """Same as ``piloc.sim.hashing.hash4``."""
    h = mix32(a + ti.u32(hashing.GOLDEN32))
    h = mix32(h ^ b)
    h = mix32(h ^ c)
    return mix32(h ^ d)


@ti.func
def occupancy_code(known: ti.i32) -> ti.u8:
    code = ti.u8(CODE_UNKNOWN)
    if known == 1:
        code = ti.u8(CODE_FREE)
    elif known == 2:
        code = ti.u8(CODE_OBSTACLE)
    return code


def build(config, sight: np.ndarray, sight_index: np.ndarray, mark_codes: np.ndarray, masks) -> types.SimpleNamespace:
    """The compile-time constants, lookup fields and shared ``@ti.func`` helpers of one world shape.

    Args: as :func:`piloc.sim.kernels.build_kernels`.
    """
    U, G, H, N = config.n_agents, config.n_targets, config.history_length, config.map_size
    NN = N * N
    SIDE = config.window
    HALF = SIDE // 2
    REACH = sight_index.shape[0] // 2
    OLDEST_AGE = len(mark_codes) - 1
    f32 = np.float32
    EVAPORATION = float(f32(1.0 - config.pheromone_decay))
    PHEROMONE_MAX = float(f32(config.pheromone_max))
    RATE = float(f32(config.time_mark_rate))
    MARK_MAX = float(f32(config.time_mark_max))
    SHOW_PHEROMONE = bool(config.pheromone_observation)
    PLACE = hashing.PURPOSE_PLACE << 16
    WALK = hashing.PURPOSE_TARGET_WALK << 16
    MAP = hashing.PURPOSE_MAP << 16

    # Shared with every other shape of the same tables (each field is one of
    # the process's few SNode trees, piloc.sim.backend.constant_field).
    sight_field = constant_field(sight, ti.i32)
    index_field = constant_field(sight_index, ti.i32)
    mark_field = constant_field(mark_codes, ti.u8)

    @ti.func
    def is_free(pool: ti.template(), m, row, col) -> ti.i32:
        free = 0
        if 0 <= row < N and 0 <= col < N:
            free = ti.i32(pool[(m * N + row) * N + col])
        return free

    @ti.func
    def visible(pool: ti.template(), m, row, col, k) -> ti.i32:
        """Is view offset ``k`` of (row, col) on the grid, with a clear line of sight?"""
        seen = 0
        r, c = row + sight_field[k, 1], col + sight_field[k, 2]
        if 0 <= r < N and 0 <= c < N:
            seen = 1
            for s in range(sight_field[k, 0]):
                if is_free(pool, m, row + sight_field[k, 3 + 2 * s], col + sight_field[k, 4 + 2 * s]) == 0:
                    seen = 0
                    break
        return seen

    # Line of sight by bit masks: one read per cell around the agent, then a
    # few AND operations per view offset, instead of walking every ray. Up to
    # 8 words (256 cells, view radius < 9); wider views walk the rays.
    MASK_WORDS = masks.words
    USE_MASKS = MASK_WORDS <= 8
    DOMAIN = len(masks.domain)
    domain_field = constant_field(masks.domain, ti.i32)
    ray_field = constant_field(masks.rays, ti.u32)

    @ti.func
    def blocked_cells(pool: ti.template(), m, row, col):
        """u32 x MASK_WORDS: bit d set where the view domain's cell d around
        (row, col) is an obstacle or off the grid (unused without masks)."""
        blocked = ti.Vector.zero(ti.u32, MASK_WORDS if USE_MASKS else 1)
        if ti.static(USE_MASKS):
            for w in ti.static(range(MASK_WORDS)):
                bits = ti.u32(0)
                for j in range(ti.static(min(32, DOMAIN - 32 * w))):
                    d = 32 * w + j
                    if is_free(pool, m, row + domain_field[d, 0], col + domain_field[d, 1]) == 0:
                        bits |= ti.u32(1) << ti.u32(j)
                blocked[w] = bits
        return blocked

    @ti.func
    def in_sight(pool: ti.template(), m, row, col, k, blocked) -> ti.i32:
        """:func:`visible`, from ``blocked_cells(pool, m, row, col)`` where masks are used."""
        seen = 0
        if ti.static(USE_MASKS):
            r, c = row + sight_field[k, 1], col + sight_field[k, 2]
            if 0 <= r < N and 0 <= c < N:
                crossing = ti.u32(0)
                for w in ti.static(range(MASK_WORDS)):
                    crossing |= blocked[w] & ray_field[k, w]
                seen = ti.select(crossing == ti.u32(0), 1, 0)
        else:
            seen = visible(pool, m, row, col, k)
        return seen

    # With the default rate the code is exactly min(age, 250): skip the table lookup.
    MARKS_ARE_AGES = bool(np.array_equal(mark_codes, np.minimum(np.arange(len(mark_codes)), 250)))
    # Mark planes age eight bytes at a time when every plane starts on a word.
    WORDS = NN % 8 == 0
    UNKNOWN_WORD = int(np.frombuffer(bytes([CODE_UNKNOWN]) * 8, dtype=np.int64)[0])
    # Then each plane also lists the words it has written a code below 255 to
    # this episode (``live_words``): only they can age, so only they are visited.
    LIVE = WORDS and MARKS_ARE_AGES

    @ti.func
    def mark_code(seen, t) -> ti.u8:
        code = ti.u8(255)
        if seen >= 0:
            if ti.static(MARKS_ARE_AGES):
                code = ti.u8(ti.min(t - seen, 250))
            else:
                code = mark_field[ti.min(t - seen, OLDEST_AGE)]
        return code

    @ti.func
    def list_live(b, plane, cell, live_words: ti.template(), live_flags: ti.template()):
        """Before a code below 255 goes to ``cell`` of mark plane ``plane`` (agent i is
        plane i, the global state plane U): list the cell's word for aging."""
        if ti.static(LIVE):
            w = cell // 8
            if live_flags[b, plane, w] == 0:
                live_flags[b, plane, w] = ti.u8(1)
                n = live_words[b, plane, 0]
                live_words[b, plane, 1 + n] = w
                live_words[b, plane, 0] = n + 1

    return types.SimpleNamespace(is_free=is_free, visible=visible, blocked_cells=blocked_cells, in_sight=in_sight, mark_code=mark_code, list_live=list_live, U=U, G=G, H=H, N=N, NN=NN, SIDE=SIDE, HALF=HALF, REACH=REACH, OLDEST_AGE=OLDEST_AGE, EVAPORATION=EVAPORATION, PHEROMONE_MAX=PHEROMONE_MAX, RATE=RATE, MARK_MAX=MARK_MAX, SHOW_PHEROMONE=SHOW_PHEROMONE, PLACE=PLACE, WALK=WALK, MAP=MAP, sight_field=sight_field, index_field=index_field, mark_field=mark_field, MASK_WORDS=MASK_WORDS, USE_MASKS=USE_MASKS, DOMAIN=DOMAIN, domain_field=domain_field, ray_field=ray_field, MARKS_ARE_AGES=MARKS_ARE_AGES, WORDS=WORDS, UNKNOWN_WORD=UNKNOWN_WORD, LIVE=LIVE)
