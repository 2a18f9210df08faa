"""Taichi kernels of one PILOC step, over state held in torch tensors.

``piloc.sim.reference`` defines what every phase computes; read it first.
One module per phase, each a ``build(L)`` that returns its ``@ti.func``
functions for one world shape; :func:`build_kernels` here is the thin
dispatcher that builds them and the two kernels that run them:

=================  ================================================================
module             what
=================  ================================================================
``layout``         packed-column constants, array types; per shape: constants,
                   lookup fields (line of sight, mark codes), shared helpers
``reset``          the ``reset`` kernel: map draw, placement, blank planes
``move``           moves, the targets' walk, trails, pheromone deposit
``sense``          line of sight, targets found, own maps, marks, the window
``pheromone``      evaporation over the scented cells
``age``            aging the time-mark codes of the live words
``exchange``       the map exchange along the links, into the observation planes
``tally``          episode ends and the fused reward terms
``__init__``       ``step``: the phases a call asks for, one task per environment
=================  ================================================================

The same phases are arranged for speed:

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
  Taichi fields rather than arguments, one field per distinct table in the
  process (each field is one of Taichi's 512 SNode trees a process, which
  a sweep over shapes would use up otherwise). The simulator checks every argument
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

from piloc.sim.kernels import (
    age,
    exchange,
    layout,
    move,
    pheromone,
    reset,
    sense,
    tally,
)
from piloc.sim.kernels.layout import (  # the packed layouts, codes and array types, re-exported
    AGENT_COL,
    AGENT_COLLIDED,
    AGENT_FOUND,
    AGENT_PHEROMONE,
    AGENT_PHEROMONE_BEFORE,
    AGENT_REEXPLORE,
    AGENT_REVEALED,
    AGENT_ROW,
    CODE_FREE,
    CODE_OBSTACLE,
    CODE_UNKNOWN,
    END_RUNNING,
    END_TERMINATED,
    END_TRUNCATED,
    ENV_END,
    ENV_EPISODE,
    ENV_FOUND,
    ENV_LINKS,
    ENV_MAP,
    ENV_SEED,
    ENV_SYNCED,
    ENV_T,
    MOVE_COLS,
    MOVE_ROWS,
    PHASE_FUSED_REWARD,
    PHASE_MOVE,
    PHASE_RANGE_LINKS,
    PHASE_SENSE,
    PHASE_STEPPING,
    TARGET_COL,
    TARGET_FOUND,
    TARGET_ROW,
    TRAIL_CODES,
    bytes1,
    bytes3,
    floats1,
    floats2,
    floats3,
    floats4,
    ints1,
    ints2,
    ints3,
    ints4,
    shorts1,
    words1,
)

__all__ = [
    "build_kernels", "launch_probe",
    "AGENT_COL",
    "AGENT_COLLIDED",
    "AGENT_FOUND",
    "AGENT_PHEROMONE",
    "AGENT_PHEROMONE_BEFORE",
    "AGENT_REEXPLORE",
    "AGENT_REVEALED",
    "AGENT_ROW",
    "CODE_FREE",
    "CODE_OBSTACLE",
    "CODE_UNKNOWN",
    "END_RUNNING",
    "END_TERMINATED",
    "END_TRUNCATED",
    "ENV_END",
    "ENV_EPISODE",
    "ENV_FOUND",
    "ENV_LINKS",
    "ENV_MAP",
    "ENV_SEED",
    "ENV_SYNCED",
    "ENV_T",
    "MOVE_COLS",
    "MOVE_ROWS",
    "PHASE_FUSED_REWARD",
    "PHASE_MOVE",
    "PHASE_RANGE_LINKS",
    "PHASE_SENSE",
    "PHASE_STEPPING",
    "TARGET_COL",
    "TARGET_FOUND",
    "TARGET_ROW",
    "TRAIL_CODES",
    "bytes1",
    "bytes3",
    "floats1",
    "floats2",
    "floats3",
    "floats4",
    "ints1",
    "ints2",
    "ints3",
    "ints4",
    "shorts1",
    "words1",
]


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
    """Compile-time specialised kernels for one world shape: the phases, and ``step`` running them.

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
    L = layout.build(config, sight, sight_index, mark_codes, masks)
    U, MARKS_ARE_AGES = L.U, L.MARKS_ARE_AGES
    reset_kernel = reset.build(L)
    move_env = move.build(L)
    sense_env = sense.build(L)
    evaporate_env = pheromone.build(L)
    aged, age_marks_env = age.build(L)
    merge_observe_env = exchange.build(L, aged)
    tally_env = tally.build(L)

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

    return types.SimpleNamespace(reset=reset_kernel, step=step)
