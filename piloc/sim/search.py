"""Planning on each agent's own map: the engine's batched breadth-first search.

The hybrid fallback planner (``plugins/fallback.py``, the ``hybrid``
plugin) and the Frontier baseline (:mod:`piloc.eval.frontier`) are built on
it.

Everything here reads the simulator's live state and never writes it:
``known`` uint8 [B, U, N, N] (the agent's obstacle map M_o: 0 unknown,
1 free, 2 obstacle), ``last_seen`` int16 [B, U, N, N] (-1 never),
``history`` int32 [B, U, H, 2] (``[..., 0, :]`` is the cell now) and
``env_info`` (step ``t``, seed, episode, map). The planners are called
between steps: they see the state after the last sensing and map exchange,
before the next move.

One Taichi kernel does all the work, one breadth-first search per
(environment, agent) pair that needs one, parallel over environments:

* **Traversable** cells are the agent's *known free* cells, 4-connected;
  unknown and obstacle cells are walls. The search starts at the agent's
  cell (traversable even if its map disagreed).
* **Neighbour order** is fixed to the action order: left, up, right, down.
  The queue is first in, first out, so "BFS order" (the order in which
  cells are discovered) is total and the same on every thread count.
* **Shortest paths** are stored as each cell's *first action*, carried
  forward from the start (the cell's BFS parent's first action; for the
  start's neighbours, the direction to them). So the action toward a goal is
  the first move of the BFS-tree path: among shortest paths, the one whose
  moves come earliest in the fixed neighbour order, step by step from the
  start. Plans are replanned by a new search from the agent's current cell
  every step, so newly learned obstacles are always respected.
* **Frontier**: a known-free cell with an on-grid 4-neighbour that is
  unknown (off-grid neighbours count as walls, not as unknown). The nearest
  frontier is the first one the search discovers; ties in distance go to BFS
  order.
* **Stalest cell**: the reachable known-free cell with the largest time mark
  ``min(mark_max, rate * (t - last_seen))``, i.e. the smallest
  ``last_seen`` up to saturation (all saturated marks tie); among ties the
  nearest, then BFS order. The agent's own cell is never a goal.
* **Goal done** (the rule of SPEC's hybrid mechanism, also used by the
  Frontier baseline). A goal chosen at step ``s`` is dropped at a later call
  at step ``t`` when: the agent stands on it (*reached*); the agent's map
  shows it as an obstacle (*known-blocked*; cannot happen to a known-free
  goal in a static world, kept for safety); the search from the agent does
  not reach it (*unreachable*); or it *has been seen*: ``last_seen[goal] >
  s``, i.e. it lay in view at a sensing after the plan was made (the
  agent's own or one received by map exchange; ``last_seen == t`` at the
  first call after such a sensing). The sensing of step ``s`` itself does
  not count: a frontier goal is usually in view when it is chosen. A plan
  also ends when its environment starts a new episode (the planner compares
  the seed, episode and map it was made in, and ``t`` going back).

Costs: a search walks only the known-free component of the agent's map and
stops as soon as what it needs is found (the goal for a plan being
followed, the first frontier for a new choice); the per-cell scratch is
allocated once and cleaned by walking the previous search's queue, so
agents that need no search cost one mask test.

This module must not use ``from __future__ import annotations``: Taichi
reads the kernel annotations as objects.
"""

import math

import numpy as np
import taichi as ti
import torch

from piloc.sim import kernels as K
from piloc.sim.backend import compiled
from piloc.sim.kernels import (  # the simulator's array types
    bytes1,
    ints1,
    ints2,
    ints3,
    ints4,
    shorts1,
)

# Tasks of the one kernel.
TASK_HYBRID, TASK_FRONTIER, TASK_QUERY = 0, 1, 2

# The kernel's runtime settings: the first SETTINGS int32 of the workspace
# (each kernel argument costs launch time, so they share the scratch buffer).
TASK = 0  # one of the tasks above
WINDOW = 1  # hybrid: positions looked back over
MAX_REPEATS = 2  # hybrid: repeats of the current cell allowed in the window
CLAIM_RANGE_SQ = 3  # squared cells between agents for a goal to be a claim; -1 claims off
CLAIM_RADIUS_SQ = 4  # squared cells around a claimed goal that are claimed
EXPLORED = 5  # 1: a frontier goal is done once it no longer borders unknown (goal_done="explored")
SETTINGS = 6
GOAL_DONE_RULES = ("seen", "explored")

# Columns of the per-agent plan table, int32 [B, U, PLAN_COLUMNS].
REQUEST = 0  # query task: search for this agent when nonzero
GOAL = 1  # goal cell, flat index row * N + col; -1 when not planning
KIND = 2  # what the goal was: KIND_FRONTIER or KIND_STALEST
SINCE = 3  # step t at which the goal was chosen
SEED, EPISODE, MAP = 4, 5, 6  # the episode the goal belongs to
ACTION = 7  # the planner's action at the last call; -1 = the policy's
OUT = 8  # in: the policy's action (hybrid); out: the action to execute
FRONTIER = 9  # last search: nearest frontier cell, -1 none found
STALEST = 10  # last search: stalest reachable cell (exhaustive searches only), -1 none
GOAL_DISTANCE = 11  # last search: path length to GOAL, -1 unreachable
PLAN_COLUMNS = 12
KIND_FRONTIER, KIND_STALEST = 1, 2



def saturation_age(config) -> int:
    """The smallest age ``t - last_seen`` whose float32 time mark reaches ``mark_max``.

    Marks grow strictly with age below it, so comparing ages capped here is
    comparing marks.
    """
    rate, top = np.float32(config.time_mark_rate), np.float32(config.time_mark_max)
    age = max(int(math.floor(float(top) / float(rate))) - 2, 0)
    while np.float32(rate * np.float32(age)) < top:
        age += 1
    return age


def planning_kernel(config):
    """The planning kernel specialised for one world shape (cached per shape).

    Returns:
        ``plan(plans, env_info, history, known, last_seen, workspace)``;
        see :class:`GridSearch`.
    """
    key = (config.map_size, config.n_agents, saturation_age(config))
    return compiled("search", key, lambda: _build(*key))


def planning_settings(task: int, config, window: int = 10, max_repeats: int = 3, claim_range: float = -1.0,
                      claim_radius: float = 0.0, goal_done: str = "seen") -> torch.Tensor:
    """int32 [SETTINGS]: the kernel's runtime settings.

    Args:
        task: TASK_HYBRID, TASK_FRONTIER or TASK_QUERY.
        config: the ``WorldConfig``.
        window: the hybrid's stuck test: positions looked back over.
        max_repeats: the hybrid's stuck test: repeats of the current cell allowed.
        claim_range: a goal held by another agent of the environment within
            this many cells (Euclidean, between the agents) counts as claimed
            when choosing a new goal; negative turns claims off.
        claim_radius: cells within this Euclidean distance of a claimed goal
            are claimed too.
        goal_done: ``"seen"`` (module doc) or ``"explored"``: a frontier goal
            is done once it no longer borders an unknown cell, instead of once
            seen; stalest goals are done when seen either way.
    """
    if goal_done not in GOAL_DONE_RULES:
        raise ValueError(f"goal_done={goal_done!r} is not known; allowed: {', '.join(map(repr, GOAL_DONE_RULES))}")
    N = config.map_size
    # Integer squared distances compare exactly with the floor of a squared range;
    # anything beyond the grid's diagonal is everywhere.
    def squared(cells):
        return int(math.floor(min(max(float(cells), 0.0), 2.0 * N) ** 2))

    values = [0] * SETTINGS
    values[TASK] = task
    values[WINDOW] = min(int(window), config.history_length)
    values[MAX_REPEATS] = int(max_repeats)
    values[CLAIM_RANGE_SQ] = squared(claim_range) if claim_range >= 0 else -1
    values[CLAIM_RADIUS_SQ] = squared(claim_radius)
    values[EXPLORED] = int(goal_done == "explored")
    return torch.tensor(values, dtype=torch.int32)


def _build(N, U, SATURATION):
    NN = N * N
    STRIDE = 2 * NN + 1  # per agent: NN path codes, NN queue cells, the queue length
    ROWS, COLS = K.MOVE_ROWS, K.MOVE_COLS

    @ti.func
    def is_frontier(known: ti.template(), map_base, cell) -> ti.i32:
        row, col = cell // N, cell % N
        result = 0
        for k in ti.static(range(4)):
            r, c = row + ROWS[k], col + COLS[k]
            if 0 <= r < N and 0 <= c < N:
                if known[map_base + r * N + c] == 0:
                    result = 1
        return result

    @ti.func
    def is_claimed(workspace: ti.template(), plans: ti.template(), history: ti.template(), b, i, cell) -> ti.i32:
        """Does another agent in range hold a goal within the claim radius of ``cell``?"""
        claimed = 0
        range_sq, radius_sq = workspace[CLAIM_RANGE_SQ], workspace[CLAIM_RADIUS_SQ]
        if range_sq >= 0:
            row, col = cell // N, cell % N
            for j in range(U):
                goal = plans[b, j, GOAL]
                if j != i and goal >= 0:
                    dy = history[b, j, 0, 0] - history[b, i, 0, 0]
                    dx = history[b, j, 0, 1] - history[b, i, 0, 1]
                    gy, gx = goal // N - row, goal % N - col
                    if dy * dy + dx * dx <= range_sq and gy * gy + gx * gx <= radius_sq:
                        claimed = 1
        return claimed

    @ti.func
    def search(b, i, t, start, goal, stop_at_goal, choosing, stop_at_frontier, plans: ti.template(),
               history: ti.template(), known: ti.template(), last_seen: ti.template(), workspace: ti.template()):
        """One BFS from ``start`` over agent (b, i)'s known-free cells.

        Leaves in ``workspace`` each discovered cell's code ``4 * distance +
        first action`` (-1 undiscovered) and in ``plans`` FRONTIER, STALEST,
        GOAL_DISTANCE; returns the goal's first action (-1 not reached).
        With ``choosing``, also tracks candidates for a new goal; FRONTIER
        and STALEST then prefer unclaimed cells (see :func:`is_claimed`).
        """
        pair = b * U + i
        map_base = pair * NN
        codes = SETTINGS + pair * STRIDE
        queue = codes + NN
        # Undo the previous search's marks: cheaper than clearing the grid.
        for k in range(workspace[queue + NN]):
            workspace[codes + workspace[queue + k]] = -1
        workspace[codes + start] = 0
        workspace[queue] = start
        head, tail = 0, 1
        frontier, frontier_claimed = -1, -1
        stalest, stalest_age, stalest_claimed, stalest_claimed_age = -1, -1, -1, -1
        goal_first, goal_distance = -1, -1
        if goal == start:
            goal_distance = 0
        stop = 0
        while head < tail:
            if stop:
                break
            cell = workspace[queue + head]
            head += 1
            code = workspace[codes + cell]
            row, col = cell // N, cell % N
            for k in ti.static(range(4)):
                r, c = row + ROWS[k], col + COLS[k]
                if 0 <= r < N and 0 <= c < N:
                    near = r * N + c
                    if known[map_base + near] == 1 and workspace[codes + near] < 0:
                        first = code & 3
                        if cell == start:
                            first = k
                        new_code = (code & ~3) + 4 + first
                        workspace[codes + near] = new_code
                        workspace[queue + tail] = near
                        tail += 1
                        if near == goal:
                            goal_first, goal_distance = first, new_code >> 2
                            if stop_at_goal:
                                stop = 1
                        if choosing:
                            if frontier < 0:
                                if is_frontier(known, map_base, near):
                                    if is_claimed(workspace, plans, history, b, i, near):
                                        if frontier_claimed < 0:
                                            frontier_claimed = near
                                    else:
                                        frontier = near
                                        if stop_at_frontier:
                                            stop = 1
                            seen = ti.i32(last_seen[map_base + near])
                            age = SATURATION
                            if seen >= 0:
                                age = ti.min(t - seen, SATURATION)
                            # Strictly larger: the nearest, then the first in BFS order, wins ties.
                            if age > stalest_age or age > stalest_claimed_age:
                                if is_claimed(workspace, plans, history, b, i, near):
                                    if age > stalest_claimed_age:
                                        stalest_claimed, stalest_claimed_age = near, age
                                elif age > stalest_age:
                                    stalest, stalest_age = near, age
        workspace[queue + NN] = tail
        if frontier < 0:
            frontier = frontier_claimed
        if stalest < 0:
            stalest = stalest_claimed
        plans[b, i, FRONTIER] = frontier
        plans[b, i, STALEST] = stalest
        plans[b, i, GOAL_DISTANCE] = goal_distance
        return goal_first

    @ti.kernel
    def plan(plans: ints3, env_info: ints2, history: ints4, known: bytes1, last_seen: shorts1, workspace: ints1):
        """One planner call for every environment (see :class:`GridSearch`)."""
        for b in range(env_info.shape[0]):
            task = workspace[TASK]
            t = env_info[b, K.ENV_T]
            seed, episode, m = env_info[b, K.ENV_SEED], env_info[b, K.ENV_EPISODE], env_info[b, K.ENV_MAP]
            # First forget every plan of an earlier episode, so that claims only see live goals.
            for i in range(U):
                if task != TASK_QUERY and plans[b, i, GOAL] >= 0:
                    if (plans[b, i, SEED] != seed or plans[b, i, EPISODE] != episode
                            or plans[b, i, MAP] != m or plans[b, i, SINCE] > t):
                        plans[b, i, GOAL] = -1
            # Agents in index order: a lower-indexed agent's new goal is a claim for the next.
            for i in range(U):
                map_base = (b * U + i) * NN
                start = history[b, i, 0, 0] * N + history[b, i, 0, 1]
                goal = plans[b, i, GOAL]
                follow, choose, query = 0, 0, 0
                if task == TASK_QUERY:
                    if plans[b, i, REQUEST] != 0:
                        query = 1
                elif goal >= 0:
                    done = 0
                    if start == goal or known[map_base + goal] == 2:
                        done = 1
                    elif workspace[EXPLORED] != 0 and plans[b, i, KIND] == KIND_FRONTIER:
                        if is_frontier(known, map_base, goal) == 0:
                            done = 1
                    elif ti.i32(last_seen[map_base + goal]) > plans[b, i, SINCE]:
                        done = 1
                    if done:
                        plans[b, i, GOAL] = -1
                        goal = -1
                        # The hybrid hands back for this step; the baseline picks its next goal now.
                        if task == TASK_FRONTIER:
                            choose = 1
                    else:
                        follow = 1
                elif task == TASK_FRONTIER:
                    choose = 1
                else:
                    # The hybrid's stuck test, over the positions this episode really had.
                    span = ti.min(workspace[WINDOW], t + 1)
                    repeats = 0
                    for h in range(span):
                        if history[b, i, h, 0] == history[b, i, 0, 0] and history[b, i, h, 1] == history[b, i, 0, 1]:
                            repeats += 1
                    if repeats > workspace[MAX_REPEATS]:
                        choose = 1
                action = -1
                if query:
                    action = search(b, i, t, start, goal, 0, 1, 0, plans, history, known, last_seen, workspace)
                if follow:
                    # Known-free cells stay known-free, so a goal reachable once stays reachable;
                    # the unreachable case is kept for safety and costs a second search.
                    action = search(b, i, t, start, goal, 1, 0, 0, plans, history, known, last_seen, workspace)
                    if action < 0:
                        plans[b, i, GOAL] = -1
                        if task == TASK_FRONTIER:
                            choose = 1
                if choose:
                    search(b, i, t, start, -1, 0, 1, 1, plans, history, known, last_seen, workspace)
                    kind = KIND_FRONTIER
                    goal = plans[b, i, FRONTIER]
                    if goal < 0:
                        kind = KIND_STALEST
                        goal = plans[b, i, STALEST]
                    if goal >= 0:
                        plans[b, i, GOAL] = goal
                        plans[b, i, KIND] = kind
                        plans[b, i, SINCE] = t
                        plans[b, i, SEED] = seed
                        plans[b, i, EPISODE] = episode
                        plans[b, i, MAP] = m
                        code = workspace[SETTINGS + (b * U + i) * STRIDE + goal]
                        action = code & 3
                        plans[b, i, GOAL_DISTANCE] = code >> 2
                plans[b, i, ACTION] = action
                if action >= 0:
                    plans[b, i, OUT] = action
                elif task != TASK_HYBRID:
                    plans[b, i, OUT] = 0

    return plan


def _flat(tensor: torch.Tensor) -> torch.Tensor:
    if not tensor.is_contiguous():
        raise ValueError("planning reads the simulator's state tensors as flat views; they must be contiguous")
    return tensor.view(-1)


class GridSearch:
    """Batched breadth-first search on every agent's own obstacle map.

    Args:
        sim: the :class:`~piloc.sim.simulator.Simulator` whose state is read.
        window: see :func:`planning_settings` (as the four below).
        max_repeats: the hybrid's repeats allowed.
        claim_range: the distance within which goals are claimed.
        claim_radius: the cells around a claimed goal that are claimed too.
        goal_done: when a plan ends, "seen" or "explored".

    Attributes:
        plans: int32 [B, U, PLAN_COLUMNS], the plan table (columns above).
        workspace: int32 [SETTINGS + B * U * (2 N^2 + 1)], allocated once: the
            settings of the current call, then per agent the search buffers:
            path codes ``4 * distance + first action`` (-1 undiscovered), the
            BFS queue, its length.
    """

    def __init__(self, sim, window: int = 10, max_repeats: int = 3, claim_range: float = -1.0,
                 claim_radius: float = 0.0, goal_done: str = "seen"):
        self.sim = sim
        config = sim.config
        B, U, N = sim.batch_size, config.n_agents, config.map_size
        self.shape = (B, U, N)
        device = sim.device
        self.kernel = planning_kernel(config)
        self.settings = {
            task: planning_settings(task, config, window, max_repeats, claim_range, claim_radius, goal_done).to(device)
            for task in (TASK_HYBRID, TASK_FRONTIER, TASK_QUERY)
        }
        self.plans = torch.full((B, U, PLAN_COLUMNS), -1, dtype=torch.int32, device=device)
        self.plans[..., REQUEST] = 0
        self.workspace = torch.full((SETTINGS + B * U * (2 * N * N + 1),), -1, dtype=torch.int32, device=device)
        self._searches()[..., -1] = 0  # no previous search to undo
        self._known, self._last_seen = _flat(sim.known), _flat(sim.last_seen)

    def _searches(self) -> torch.Tensor:
        B, U, N = self.shape
        return self.workspace[SETTINGS:].view(B, U, 2 * N * N + 1)

    def run(self, task: int, actions: torch.Tensor | None = None) -> None:
        """Launch the kernel once for all environments.

        Args:
            task: TASK_HYBRID (agents planning follow their goal; stuck agents
                choose one; ACTION -1 hands back and OUT keeps ``actions``),
                TASK_FRONTIER (every agent follows its goal or chooses the
                next; claims apply; OUT 0 for an agent with nowhere to go) or
                TASK_QUERY (agents with REQUEST set get an exhaustive search;
                nothing else changes).
            actions: int32 [B, U], the policy's actions (TASK_HYBRID).
        """
        sim = self.sim
        self.workspace[:SETTINGS] = self.settings[task]
        if actions is not None:
            self.plans[..., OUT] = actions
        self.kernel(self.plans, sim.env_info, sim.history, self._known, self._last_seen, self.workspace)

    def search(self, mask: torch.Tensor | None = None, goals: torch.Tensor | None = None) -> dict:
        """Exhaustive searches from the masked agents' cells (for tests and tools).

        Args:
            mask: bool-like [B, U], which agents to search for (default all).
            goals: int32 [B, U, 2] goal cells (row, col), or None.
        Returns:
            a dict of ``distance`` int32 [B, U, N, N] (-1 unreachable or not
            searched), ``frontier`` and ``stalest`` int32 [B, U, 2] (row, col;
            -1 none), ``action`` int32 [B, U] (first action of a shortest path
            to the goal; -1 unreachable, no goal, or already there) and
            ``goal_distance`` int32 [B, U] (-1 unreachable).
        """
        B, U, N = self.shape
        plans = self.plans
        saved = plans.clone()
        plans[..., REQUEST] = 1 if mask is None else torch.as_tensor(mask).to(torch.int32)
        if goals is None:
            plans[..., GOAL] = -1
        else:
            goals = torch.as_tensor(goals).to(torch.int32)
            plans[..., GOAL] = torch.where(goals[..., 0] >= 0, goals[..., 0] * N + goals[..., 1], -1)
        self.run(TASK_QUERY)
        searched = plans[..., REQUEST] != 0
        codes = self._searches()[..., : N * N].reshape(B, U, N, N)
        distance = torch.where((codes >= 0) & searched[..., None, None], codes >> 2, -1)

        def cells(column):
            flat = torch.where(searched, plans[..., column], -1)
            return torch.stack([torch.where(flat >= 0, flat // N, -1), torch.where(flat >= 0, flat % N, -1)], -1)

        result = {
            "distance": distance,
            "frontier": cells(FRONTIER),
            "stalest": cells(STALEST),
            "action": torch.where(searched, plans[..., ACTION], -1),
            "goal_distance": torch.where(searched, plans[..., GOAL_DISTANCE], -1),
        }
        plans.copy_(saved)
        return result

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Copies of the plans and the search scratch (the next search cleans the scratch by
        walking the last one's queue, so exact resume needs both)."""
        return {"plans": self.plans.clone(), "workspace": self.workspace.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict` in place (the kernel keeps its bindings)."""
        for name in ("plans", "workspace"):
            target = getattr(self, name)
            if name not in state or tuple(state[name].shape) != tuple(target.shape):
                raise ValueError(f"planner state {name!r} is missing or does not fit this planner "
                                 f"({tuple(target.shape)}); was the world config changed?")
            target.copy_(state[name])

    def rows_state(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """Copies of the plans and search scratch of the environments ``rows`` (bool [B]) selects."""
        return {"plans": self.plans[rows], "searches": self._searches()[rows]}

    def load_rows_state(self, rows: torch.Tensor, state: dict[str, torch.Tensor]) -> None:
        """Put back what :meth:`rows_state` copied for the same ``rows``."""
        self.plans[rows] = state["plans"]
        self._searches()[rows] = state["searches"]

    def forget(self, mask: torch.Tensor) -> None:
        """Drop the goals of every agent in the masked environments (uint8 [B])."""
        restarted = torch.as_tensor(mask, device=self.plans.device) != 0
        self.plans[..., GOAL].masked_fill_(restarted[:, None], -1)
        self.plans[..., ACTION].masked_fill_(restarted[:, None], -1)

    def goals(self) -> torch.Tensor:
        """int32 [B, U, 2]: each agent's current goal (row, col), -1 when it has none."""
        N = self.shape[2]
        goal = self.plans[..., GOAL]
        return torch.stack([torch.where(goal >= 0, goal // N, -1), torch.where(goal >= 0, goal % N, -1)], -1)
