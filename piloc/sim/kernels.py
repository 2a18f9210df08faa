"""Taichi kernels of one PILOC step, over state held in torch tensors.

``piloc.sim.reference`` defines what every phase computes; read it first.
Here the same phases are arranged for speed:

* State arrives as typed ``ti.types.ndarray`` arguments, zero-copy views of
  the simulator's torch tensors. The large per-cell arrays come flattened
  to 1-D and are indexed by hand: row bases are computed once per row and
  the inner loop walks contiguous memory (multi-dimensional ndarray indexing
  costs several times more per element on the CPU).
* The outermost loop of each kernel is the parallel one, over
  environments; each environment is one task, so its cells stay in cache
  from the move to the last time mark. Inner loops are plain.
* Shapes and settings are compile-time constants: :func:`build_kernels` is
  called once per world shape, so loops over agents unroll and every
  constant folds. Small constant tables (line of sight, mark codes) live in
  Taichi fields rather than arguments. The simulator checks every argument
  once (``piloc.sim.launch``), so a launch costs about 80 us, not 20 us
  per tensor argument.
* One ``step`` kernel runs the phases it is asked for: the move (agent
  moves, target walk, trails, pheromone deposit), then the sensing
  (evaporation, aging of time marks, sensing, map exchange). A comm
  strategy picks the links in between from the new positions, so a step
  is two launches; when the strategy's links are the plain range graph
  the kernel builds them itself and a step is one launch, one task per
  environment from the move to the last time mark.
* At B = 1024 a step is bound by the memory it touches, so the state is
  small (``last_seen`` is int16) and the kernels touch as little as they
  can:

  - Time marks are aged in place. With the default rate a mark's byte code
    is its age, min(t - last_seen, 250), so one step adds 1 to every code
    below 250 (255, never seen, stays). That runs eight codes at a time on
    64-bit words, over only the words the plane has written a mark to this
    episode (``live_words``; a word is listed when sensing or a merge first
    writes to it). While all agents' maps are the same (``ENV_SYNCED``),
    every plane holds the global state's codes, so those are aged once and
    stored to all planes. Sensing writes code 0 where it looks, a merge the
    code of the later step it brings. With any other rate the codes are rebuilt
    from ``last_seen`` over the map's *seeable* cells each step (free cells
    and obstacles with a free 8-neighbour; nothing else is ever in view).
  - The map exchange visits only cells where the agents' maps can differ:
    the words the global state's mark plane lists (cells some agent has
    seen), or, while every agent hears every other (``ENV_SYNCED``), only
    the squares around the agents.
  - Pheromone is nonzero only on cells agents have stood on, so each
    environment lists those cells (``pheromone_cells``) and evaporation
    walks the list: the same float32 products as the reference's
    whole-field pass, and a cell leaves the list when it reaches 0.
  - Line of sight reads the cells around the agent once into a bit mask of
    blocked cells and tests each view offset's ray against it with a few
    AND operations (``piloc.sim.los.sight_masks``); views of more than 256
    cells walk the rays instead.
  - Occupancy codes are written only where a cell is new to an agent (or
    arrives in a merge), trail and agent cells where agents move.
    ``reset`` writes the blank observation once.

Packed layouts:

* ``env_info`` int32 [B, 8]: map id, env seed (uint32 bits), episode, t,
  1 while all agents' maps are the same (set by a
  reset and by an exchange in which every agent hears every other), targets
  found so far, the last exchange's links (off-diagonal, nonzero), and how
  the last step left the episode (``END_*``: running, terminated: every
  target found, truncated: ``t`` reached ``max_steps``).
* ``reward`` float32 [B, U]: the fused reward terms of the last step
  (``piloc.sim.reward``), written only with ``PHASE_FUSED_REWARD``, from the
  packed coefficients ``reward_coef`` float32 [``reward.COEFFICIENTS``].
* ``agent_ints`` int32 [B, U, 5]: row, col, collided, newly revealed, targets found.
* ``agent_floats`` float32 [B, U, 3]: re-exploration sum, pheromone window
  sum now, one step earlier.
* ``targets`` int32 [B, G, 3]: row, col, found (0 no, 1 yes; 2 only while
  sensing: found this step by an earlier agent, which still counts for later ones).
* ``free_cells`` int32 [M, 1 + F]: count of free cells, then their flat indices.
* ``seeable_cells`` int32 [M, 1 + S]: the same for the seeable cells.
* ``live_words`` int32 [B, U + 1, 1 + W] (W = ceil(N*N / 8)): per mark plane
  (agent i's is plane i, the global state's plane U), the count of 8-cell
  words holding a code below 255, then their indices within the plane;
  ``live_flags`` uint8 [B, U + 1, W]: 1 for the listed words.
* ``pheromone_cells`` int32 [B, 1 + F]: count of cells with pheromone, then their flat indices.
* ``last_seen`` int16 [B, U, N, N] (-1 never) and ``known`` uint8 [B, U, N, N], flat.
* ``grid`` uint8 [B, U, 3, N, N] and ``state`` uint8 [B, 4, N, N], flat.
"""

import functools
import types

import numpy as np
import taichi as ti

from piloc.sim import hashing
from piloc.sim import reward as R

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


@functools.lru_cache(maxsize=None)
def launch_probe():
    """A small kernel ``probe(out int32 [n], source int32 [m], offset)`` that the bound-launch
    self-check (``piloc.sim.launch.bound_path_works``) runs both ways and compares."""

    @ti.kernel
    def probe(out: ints1, source: ints1, offset: ti.i32):
        for i in range(out.shape[0]):
            out[i] = source[(i * 5) % source.shape[0]] + offset * i

    return probe


def build_kernels(config, sight: np.ndarray, sight_index: np.ndarray, mark_codes: np.ndarray,
                  masks) -> types.SimpleNamespace:
    """Compile-time specialised kernels for one world shape.

    Args:
        config: the validated ``WorldConfig``.
        sight: int32 [K, 3 + 2L] line-of-sight table (ray length, dy, dx, ray cells).
        sight_index: int32 [2R+1, 2R+1] offset -> row of ``sight``, -1 out of range.
        mark_codes: uint8 [A+1] byte code of a cell last seen ``age`` steps
            ago, for ``age`` up to the age A at which the mark saturates.
        masks: the same geometry as bit masks (``piloc.sim.los.SightMasks``).
    Returns:
        a namespace with the kernels ``reset`` and ``step``.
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

    sight_field = ti.field(ti.i32, shape=sight.shape)
    sight_field.from_numpy(sight)
    index_field = ti.field(ti.i32, shape=sight_index.shape)
    index_field.from_numpy(sight_index)
    mark_field = ti.field(ti.u8, shape=mark_codes.shape)
    mark_field.from_numpy(mark_codes)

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
    domain_field = ti.field(ti.i32, shape=masks.domain.shape)
    domain_field.from_numpy(masks.domain)
    ray_field = ti.field(ti.u32, shape=masks.rays.shape)
    ray_field.from_numpy(masks.rays)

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
                # Agents then targets on distinct free cells: a hashed pick,
                # moved on to the next untaken free cell while taken.
                for entity in range(U + G):
                    pick = ti.i32(hash4(seed, episode, ti.u32(0), ti.u32(PLACE) | ti.u32(entity)) % ti.u32(count))
                    cell = free_cells[m, 1 + pick]
                    taken = 1
                    while taken:
                        taken = 0
                        for other in range(entity):
                            other_cell = 0
                            if other < U:
                                other_cell = agent_ints[b, other, AGENT_ROW] * N + agent_ints[b, other, AGENT_COL]
                            else:
                                other_cell = targets[b, other - U, TARGET_ROW] * N + targets[b, other - U, TARGET_COL]
                            if other_cell == cell:
                                taken = 1
                        if taken:
                            pick = (pick + 1) % count
                            cell = free_cells[m, 1 + pick]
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
                            if k >= 0 and in_sight(pool, m, row, col, k, blocked):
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

    E, RE, CO, PH, TF = (R.OFFSETS[kind] for kind in R.FUSED_KINDS)

    @ti.func
    def tally_env(b, max_steps, fused_reward, env_info: ti.template(), agent_ints: ti.template(),
                  agent_floats: ti.template(), reward: ti.template(), coef: ti.template()):
        """After a step's sensing (which counted the targets found so far): how the
        step left the episode, and (``fused_reward``) the fused reward terms per agent,
        ``piloc.sim.reward`` operation for operation in float32."""
        end = END_RUNNING
        if env_info[b, ENV_FOUND] == G:
            end = END_TERMINATED
        elif env_info[b, ENV_T] >= max_steps:
            end = END_TRUNCATED
        env_info[b, ENV_END] = end
        if fused_reward:
            for i in ti.static(range(U)):
                revealed = ti.f32(agent_ints[b, i, AGENT_REVEALED])
                reexplore = coef[RE + 4]
                if agent_ints[b, i, AGENT_FOUND] <= 0:
                    reexplore = coef[RE + 2] * agent_floats[b, i, AGENT_REEXPLORE] + coef[RE + 3]
                before = agent_floats[b, i, AGENT_PHEROMONE_BEFORE]
                drop = before - agent_floats[b, i, AGENT_PHEROMONE]
                relative = ti.f32(0.0)
                if before > 0:
                    relative = drop / before
                values = ti.Vector([coef[E + 2] * revealed, reexplore,
                                    -coef[CO + 2] * ti.f32(agent_ints[b, i, AGENT_COLLIDED]),
                                    coef[PH + 2] * relative + coef[PH + 3] * drop,
                                    coef[TF + 2] * ti.f32(agent_ints[b, i, AGENT_FOUND])], dt=ti.f32)
                # Weighted sum of the present terms in FUSED_KINDS order; the first one
                # present starts it (no "0 +"), as a torch sum of the same terms would.
                total, started = ti.f32(0.0), 0
                for k in ti.static(range(5)):
                    at = ti.static((E, RE, CO, PH, TF)[k])
                    if coef[at] != 0:
                        weighted = coef[at + 1] * values[k]
                        total = ti.select(started != 0, total + weighted, weighted)
                        started = 1
                reward[b, i] = total

    @ti.kernel
    def step(actions: ints2, mask: bytes1, phases: ti.i32, limit: ti.i32, max_steps: ti.i32, links: bytes3, pool: bytes1,
             env_info: ints2, seeable_cells: ints2, agent_ints: ints3, agent_floats: floats3,
             history: ints4, targets: ints3, known: bytes1, last_seen: shorts1, pheromone: floats1,
             pheromone_cells: ints2, window: floats4, grid: bytes1, state: bytes1,
             grid_words: words1, state_words: words1, live_words: ints3, live_flags: bytes3, reward: floats2,
             reward_coef: floats1):
        """The phases of a step that ``phases`` names (bits, see :data:`PHASE_MOVE` ...), one
        task per environment so its cells stay in cache from the move to the last time mark.

        ``PHASE_MOVE``: phases 1-2, moves, target walk, trails, pheromone deposit.
        ``PHASE_RANGE_LINKS``: then write ``links`` as the range graph, agents i != j
        linked when their squared distance is at most ``limit``.
        ``PHASE_SENSE``: phases 3-5, sensing, map exchange along ``links``, observations;
        with ``PHASE_STEPPING`` also evaporation, aging and target finding (not right
        after a reset), then the tally (targets found, episode end against
        ``max_steps``) and, with ``PHASE_FUSED_REWARD``, the fused reward terms.
        One kernel for all of them compiles the sensing code once.
        """
        for b in range(mask.shape[0]):
            if mask[b] != 0:
                if phases & PHASE_MOVE:
                    move_env(b, actions, pool, env_info, agent_ints, history, targets, pheromone,
                             pheromone_cells, grid, state)
                if phases & PHASE_RANGE_LINKS:
                    for i in ti.static(range(U)):
                        for j in ti.static(range(U)):
                            linked = 0
                            if ti.static(i != j):
                                dy = agent_ints[b, i, AGENT_ROW] - agent_ints[b, j, AGENT_ROW]
                                dx = agent_ints[b, i, AGENT_COL] - agent_ints[b, j, AGENT_COL]
                                if dy * dy + dx * dx <= limit:
                                    linked = 1
                            links[b, i, j] = ti.u8(linked)
                if phases & PHASE_SENSE:
                    stepping = phases & PHASE_STEPPING
                    if stepping:
                        evaporate_env(b, agent_ints, pheromone, pheromone_cells, state)
                        if ti.static(MARKS_ARE_AGES):
                            age_marks_env(b, env_info, seeable_cells, live_words, grid, state,
                                          grid_words, state_words)
                    sense_env(b, stepping, pool, env_info, agent_ints, agent_floats, targets, known,
                              last_seen, pheromone, window, grid, state, live_words, live_flags)
                    merge_observe_env(b, links, agent_ints, env_info, seeable_cells, known, last_seen, grid, state,
                                      live_words, live_flags)
                    if stepping:
                        tally_env(b, max_steps, phases & PHASE_FUSED_REWARD, env_info, agent_ints, agent_floats,
                                  reward, reward_coef)

    return types.SimpleNamespace(reset=reset, step=step)
