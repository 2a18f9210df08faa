"""A plain numpy reference of the PILOC world, written for clarity, not speed.

This module *defines* the step semantics; the Taichi kernels in
``piloc.sim.kernels`` must reproduce it (integers exactly, floats within
1e-5), and the tests hold them to it. It loops over environments, agents and
cells in Python, so use it on a handful of environments only.

One step, in order (SPEC "Entities and one step"):

1. agents move (a blocked move is a collision) and unfound targets random-walk,
   both from the state at ``t``; positions are pushed onto the history; ``t += 1``;
2. pheromone: each agent adds 1 at its cell, clip at ``P_max``, evaporate;
3. sensing: each agent marks the cells it sees in its own maps, collecting
   the reward quantities; targets seen by any agent are found;
4. communication: every agent merges the pre-exchange maps of the agents it
   is linked to (``links[b, i, j]`` means i receives j's maps);
5. observations are encoded from the merged maps.

Reset places agents and targets on distinct free cells, senses (without
finding targets, which only happens in a step) and exchanges maps, so the
first observation already shows what the agents see at their start cells.
"""

from __future__ import annotations

import numpy as np

from piloc.sim import hashing, reward
from piloc.sim.config import WorldConfig
from piloc.sim.los import sight_table

# Action deltas (row, col) in the paper's order: left, up, right, down.
MOVES = ((0, -1), (-1, 0), (0, 1), (1, 0))

UNKNOWN, FREE, OBSTACLE = 0, 1, 2

# Observation byte codes (see docs/explanation/environment.md).
OCCUPANCY_CODE = {UNKNOWN: 127, FREE: 0, OBSTACLE: 255}
UNEXPLORED_CODE = 255
MARK_LEVELS = 250
HISTORY_CODES = (255, 170, 85)


def mark_code(age: int, config: WorldConfig) -> int:
    """Byte code of the time mark of a cell last seen ``age`` steps ago.

    The mark is ``min(max, rate * age)``; it is stored as
    ``round(250 * mark / max)`` so that with the default rate the code is
    exactly ``min(age, 250)``. Computed in float32 to match the kernels.
    """
    f32 = np.float32
    mark = min(f32(config.time_mark_max), f32(config.time_mark_rate) * f32(age))
    return int(np.floor(f32(mark) / f32(config.time_mark_max) * f32(MARK_LEVELS) + f32(0.5)))


def fused_reward(quantities: dict, coefficients) -> np.ndarray:
    """float32 [B, U]: the weighted sum of the fused reward terms present in ``coefficients``.

    Args:
        quantities: ``newly_revealed``, ``found_by_agent``, ``collided`` (int)
            and ``reexplore_sum``, ``pheromone_sum``, ``pheromone_sum_before``
            (float32), each [B, U] (numpy arrays or CPU tensors).
        coefficients: a packed vector (``piloc.sim.reward.pack``).
    """
    f32 = np.float32
    q = {key: np.asarray(value) for key, value in quantities.items()}
    coef = np.asarray(coefficients, f32)
    e, re_, co, ph, tf = (reward.OFFSETS[kind] for kind in reward.FUSED_KINDS)
    before, now = q["pheromone_sum_before"].astype(f32), q["pheromone_sum"].astype(f32)
    drop = before - now
    safe = np.where(before > 0, before, f32(1))
    relative = np.where(before > 0, drop / safe, f32(0))
    found = q["found_by_agent"]
    values = [
        coef[e + 2] * q["newly_revealed"].astype(f32),
        np.where(found > 0, coef[re_ + 4], coef[re_ + 2] * q["reexplore_sum"].astype(f32) + coef[re_ + 3]),
        -coef[co + 2] * q["collided"].astype(f32),
        coef[ph + 2] * relative + coef[ph + 3] * drop,
        coef[tf + 2] * found.astype(f32),
    ]
    total = None
    for start, value in zip((e, re_, co, ph, tf), values):
        if coef[start] != 0:
            weighted = (coef[start + 1] * value).astype(f32)
            total = weighted if total is None else (total + weighted).astype(f32)
    return np.zeros(found.shape, f32) if total is None else total


def range_links(positions: np.ndarray, comm_range: float) -> np.ndarray:
    """Links between agents within ``comm_range`` of each other.

    Args:
        positions: int [B, U, 2] cells (row, col).
    Returns:
        uint8 [B, U, U]; 1 where i and j (i != j) are within range.
    """
    delta = positions[:, :, None, :].astype(np.int64) - positions[:, None, :, :]
    distance_sq = (delta**2).sum(-1)
    linked = distance_sq <= comm_range * comm_range
    u = positions.shape[1]
    linked &= ~np.eye(u, dtype=bool)[None]
    return linked.astype(np.uint8)


class ReferenceWorld:
    """The reference simulator for ``B`` environments over one map pool.

    Args:
        config: world settings (validated here).
        maps: bool [M, N, N], True where a cell is free.
    """

    def __init__(self, config: WorldConfig, maps: np.ndarray):
        self.config = config.validate()
        self.maps = np.asarray(maps, dtype=bool)
        self.sight = sight_table(float(config.view_radius))
        self.free_cells = [np.flatnonzero(m.reshape(-1)) for m in self.maps]
        #: The fused reward terms ``step`` reports (``piloc.sim.reward.pack``); SPEC's by default.
        self.reward_coefficients = reward.PAPER.copy()

    # ------------------------------------------------------------------ helpers
    def _is_free(self, b: int, row: int, col: int) -> bool:
        n = self.config.map_size
        return 0 <= row < n and 0 <= col < n and bool(self.maps[self.map_id[b], row, col])

    def _visible(self, b: int, origin: tuple[int, int], k: int) -> bool:
        """Is view offset ``k`` of ``origin`` in the grid with a clear line of sight?"""
        dy, dx = self.sight.offsets[k]
        n = self.config.map_size
        row, col = origin[0] + dy, origin[1] + dx
        if not (0 <= row < n and 0 <= col < n):
            return False
        for step in range(self.sight.ray_lengths[k]):
            ry, rx = self.sight.rays[k, step]
            if not self._is_free(b, origin[0] + ry, origin[1] + rx):
                return False
        return True

    def _offset_index(self, dy: int, dx: int) -> int:
        reach = self.sight.reach
        if abs(dy) > reach or abs(dx) > reach:
            return -1
        return int(self.sight.index[dy + reach, dx + reach])

    def _mark(self, age: int) -> np.float32:
        f32 = np.float32
        return min(f32(self.config.time_mark_max), f32(self.config.time_mark_rate) * f32(age))

    # -------------------------------------------------------------------- reset
    def reset(self, env_seeds, map_ids=None) -> dict:
        """Start episode 0 of every environment.

        Args:
            env_seeds: B per-environment seeds (uint32 values).
            map_ids: optional B map indices for this first episode.
        """
        c = self.config
        b_count, u, g, n = len(env_seeds), c.n_agents, c.n_targets, c.map_size
        self.env_seed = np.asarray([s & hashing.MASK32 for s in env_seeds], dtype=np.int64)
        self.episode = np.zeros(b_count, np.int64)
        self.t = np.zeros(b_count, np.int64)
        self.map_id = np.zeros(b_count, np.int64)
        self.agent_pos = np.zeros((b_count, u, 2), np.int64)
        self.history = np.zeros((b_count, u, c.history_length, 2), np.int64)
        self.target_pos = np.zeros((b_count, g, 2), np.int64)
        self.target_found = np.zeros((b_count, g), np.int64)
        self.known = np.zeros((b_count, u, n, n), np.int64)
        self.last_seen = np.full((b_count, u, n, n), -1, np.int64)
        self.pheromone = np.zeros((b_count, n, n), np.float32)
        self.pheromone_sum = np.zeros((b_count, u), np.float32)
        self.pheromone_sum_before = np.zeros((b_count, u), np.float32)
        self._clear_step_quantities(b_count, u)
        for b in range(b_count):
            self._reset_env(b, None if map_ids is None else int(map_ids[b]))
        return self.observe()

    def _clear_step_quantities(self, b_count: int, u: int) -> None:
        self.collided = np.zeros((b_count, u), np.int64)
        self.newly_revealed = np.zeros((b_count, u), np.int64)
        self.reexplore_sum = np.zeros((b_count, u), np.float32)
        self.found_by_agent = np.zeros((b_count, u), np.int64)
        self.found_now = np.zeros(b_count, np.int64)

    def _reset_env(self, b: int, map_id: int | None) -> None:
        c = self.config
        seed, episode = int(self.env_seed[b]), int(self.episode[b])
        if map_id is None:
            map_id = hashing.hash4(seed, episode, 0, hashing.stream(hashing.PURPOSE_MAP)) % len(self.maps)
        self.map_id[b] = map_id
        self.t[b] = 0
        free = self.free_cells[map_id]
        # Agents then targets, drawn without replacement: entity e takes the r-th
        # free cell not taken yet (free cells in row-major order), r uniform in
        # 0..len(free)-e-1 (SPEC: every allowed placement equally likely).
        taken: list[int] = []
        for entity in range(c.n_agents + c.n_targets):
            rank = hashing.hash4(seed, episode, 0, hashing.stream(hashing.PURPOSE_PLACE, entity)) % (len(free) - entity)
            untaken = [int(cell) for cell in free if int(cell) not in taken]
            taken.append(untaken[rank])
        cells = np.asarray([divmod(cell, c.map_size) for cell in taken], np.int64)
        self.agent_pos[b] = cells[: c.n_agents]
        self.target_pos[b] = cells[c.n_agents :]
        self.history[b] = self.agent_pos[b][:, None, :]
        self.target_found[b] = 0
        self.known[b] = UNKNOWN
        self.last_seen[b] = -1
        self.pheromone[b] = 0
        self.pheromone_sum[b] = 0
        self.pheromone_sum_before[b] = 0
        self._sense(b, find_targets=False)
        self._exchange(b, range_links(self.agent_pos[b : b + 1], c.comm_range)[0])
        self.collided[b] = self.newly_revealed[b] = self.found_by_agent[b] = 0
        self.reexplore_sum[b] = 0
        self.found_now[b] = 0

    # --------------------------------------------------------------------- step
    def step(self, actions: np.ndarray, links: np.ndarray | None = None, autoreset: bool = True) -> dict:
        """Advance every environment one step.

        Args:
            actions: int [B, U] in 0..3.
            links: optional uint8 [B, U, U]; default: ``range_links`` after moving.
        Returns:
            dict with ``obs`` (see ``observe``), ``reward`` float32 [B, U],
            ``terminated`` / ``truncated`` bool [B], and the step quantities.
        """
        c = self.config
        b_count = len(self.env_seed)
        self._clear_step_quantities(b_count, c.n_agents)
        for b in range(b_count):
            self._move(b, actions[b])
            self._deposit_and_evaporate(b)
            self.pheromone_sum_before[b] = self.pheromone_sum[b]
            self._sense(b, find_targets=True)
        if links is None:
            links = range_links(self.agent_pos, c.comm_range)
        for b in range(b_count):
            self._exchange(b, links[b])
        terminated = self.target_found.all(axis=1)
        truncated = (self.t >= c.max_steps) & ~terminated
        result = {
            "reward": self.reward(self.reward_coefficients),
            "terminated": terminated.copy(),
            "truncated": truncated.copy(),
            "collided": self.collided.copy(),
            "newly_revealed": self.newly_revealed.copy(),
            "reexplore_sum": self.reexplore_sum.copy(),
            "found_by_agent": self.found_by_agent.copy(),
            "pheromone_sum": self.pheromone_sum.copy(),
            "pheromone_sum_before": self.pheromone_sum_before.copy(),
        }
        if autoreset:
            for b in np.flatnonzero(terminated | truncated):
                self.episode[b] += 1
                self._reset_env(int(b), None)
        result["obs"] = self.observe()
        return result

    def _move(self, b: int, actions) -> None:
        c = self.config
        seed, episode, t_next = int(self.env_seed[b]), int(self.episode[b]), int(self.t[b]) + 1
        for i in range(c.n_agents):
            dy, dx = MOVES[int(actions[i])]
            row, col = self.agent_pos[b, i]
            if self._is_free(b, row + dy, col + dx):
                self.agent_pos[b, i] = (row + dy, col + dx)
            else:
                self.collided[b, i] = 1
        for g in range(c.n_targets):
            if self.target_found[b, g]:
                continue
            row, col = self.target_pos[b, g]
            options = [(dy, dx) for dy, dx in MOVES if self._is_free(b, row + dy, col + dx)]
            if options:
                draw = hashing.hash4(seed, episode, t_next, hashing.stream(hashing.PURPOSE_TARGET_WALK, g))
                dy, dx = options[draw % len(options)]
                self.target_pos[b, g] = (row + dy, col + dx)
        self.history[b, :, 1:] = self.history[b, :, :-1].copy()
        self.history[b, :, 0] = self.agent_pos[b]
        self.t[b] = t_next

    def _deposit_and_evaporate(self, b: int) -> None:
        c = self.config
        deposit = np.zeros((c.map_size, c.map_size), np.float32)
        for row, col in self.agent_pos[b]:
            deposit[row, col] += 1
        clipped = np.minimum(self.pheromone[b] + deposit, np.float32(c.pheromone_max))
        self.pheromone[b] = clipped * np.float32(1.0 - c.pheromone_decay)

    def _sense(self, b: int, find_targets: bool) -> None:
        c = self.config
        t = int(self.t[b])
        found_before = self.target_found[b].copy()
        for i in range(c.n_agents):
            origin = tuple(int(v) for v in self.agent_pos[b, i])
            revealed, reexplore = 0, np.float32(0)
            for k in range(len(self.sight.offsets)):
                if not self._visible(b, origin, k):
                    continue
                row, col = origin[0] + self.sight.offsets[k][0], origin[1] + self.sight.offsets[k][1]
                if self.maps[self.map_id[b], row, col]:
                    if self.known[b, i, row, col] == UNKNOWN:
                        revealed += 1
                    seen = self.last_seen[b, i, row, col]
                    mark = np.float32(c.time_mark_max) if seen < 0 else self._mark(t - seen)
                    reexplore = np.float32(reexplore + (np.float32(1) + mark / np.float32(c.time_mark_max)))
                    self.known[b, i, row, col] = FREE
                else:
                    self.known[b, i, row, col] = OBSTACLE
                self.last_seen[b, i, row, col] = t
            self.newly_revealed[b, i] = revealed
            self.reexplore_sum[b, i] = reexplore
            if find_targets:
                for g in range(c.n_targets):
                    if found_before[g]:
                        continue
                    k = self._offset_index(*(self.target_pos[b, g] - self.agent_pos[b, i]))
                    if k >= 0 and self._visible(b, origin, k):
                        self.found_by_agent[b, i] += 1
                        self.target_found[b, g] = 1
            self.pheromone_sum[b, i] = self._window(b, i).sum(dtype=np.float32)
        self.found_now[b] = int(self.target_found[b].sum() - found_before.sum())

    def _window(self, b: int, i: int) -> np.ndarray:
        """float32 [l, l], the pheromone around agent i; off-grid cells read 0."""
        c = self.config
        half = c.window // 2
        window = np.zeros((c.window, c.window), np.float32)
        row, col = self.agent_pos[b, i]
        for wy in range(c.window):
            for wx in range(c.window):
                y, x = row + wy - half, col + wx - half
                if 0 <= y < c.map_size and 0 <= x < c.map_size:
                    window[wy, wx] = self.pheromone[b, y, x]
        return window

    def _exchange(self, b: int, links: np.ndarray) -> None:
        known, last_seen = self.known[b].copy(), self.last_seen[b].copy()
        for i in range(self.config.n_agents):
            for j in range(self.config.n_agents):
                if i != j and links[i, j]:
                    # Free and obstacle never conflict, so the union is a max of codes.
                    self.known[b, i] = np.maximum(self.known[b, i], known[j])
                    self.last_seen[b, i] = np.maximum(self.last_seen[b, i], last_seen[j])

    # ---------------------------------------------------------------- rewards
    def reward(self, coefficients: np.ndarray | None = None) -> np.ndarray:
        """float32 [B, U]: the fused reward terms (:func:`fused_reward`) of the last step.

        Args:
            coefficients: a packed vector (``piloc.sim.reward.pack``); default
                SPEC's reward with the paper's weights (``reward.PAPER``).
        """
        quantities = {"newly_revealed": self.newly_revealed, "found_by_agent": self.found_by_agent,
                      "reexplore_sum": self.reexplore_sum, "collided": self.collided,
                      "pheromone_sum": self.pheromone_sum, "pheromone_sum_before": self.pheromone_sum_before}
        return fused_reward(quantities, reward.PAPER if coefficients is None else coefficients)

    # ------------------------------------------------------------ observation
    def observe(self) -> dict:
        """Encode every agent's observation and the global state.

        Returns:
            ``grid`` uint8 [B, U, 3, N, N] (occupancy, time mark, trail),
            ``pheromone`` float32 [B, U, l, l], ``state`` uint8 [B, 4, N, N].
        """
        c = self.config
        b_count, u, n = len(self.env_seed), c.n_agents, c.map_size
        grid = np.zeros((b_count, u, 3, n, n), np.uint8)
        window = np.zeros((b_count, u, c.window, c.window), np.float32)
        state = np.zeros((b_count, 4, n, n), np.uint8)
        occupancy = np.array([OCCUPANCY_CODE[k] for k in (UNKNOWN, FREE, OBSTACLE)], np.uint8)
        for b in range(b_count):
            t = int(self.t[b])
            grid[b, :, 0] = occupancy[self.known[b]]
            grid[b, :, 1] = self._mark_codes(self.last_seen[b], t)
            for i in range(u):
                # Oldest first so that the newest position wins where they coincide.
                for age in (2, 1, 0):
                    row, col = self.history[b, i, age]
                    grid[b, i, 2, row, col] = HISTORY_CODES[age]
                window[b, i] = self._window(b, i)
            state[b, 0] = occupancy[self.known[b].max(axis=0)]
            state[b, 1] = self._mark_codes(self.last_seen[b].max(axis=0), t)
            for row, col in self.agent_pos[b]:
                state[b, 2, row, col] = 255
            if c.pheromone_observation:  # otherwise the ablation hides the field: channel 3 stays 0
                level = np.minimum(self.pheromone[b], np.float32(c.pheromone_max))
                codes = np.floor(level / np.float32(c.pheromone_max) * np.float32(255) + np.float32(0.5))
                state[b, 3] = codes.astype(np.uint8)
        return {"grid": grid, "pheromone": window, "state": state}

    def _mark_codes(self, last_seen: np.ndarray, t: int) -> np.ndarray:
        """uint8 codes of an array of last-seen steps at time ``t`` (``mark_code`` per cell)."""
        codes = {age: mark_code(age, self.config) for age in np.unique(t - last_seen[last_seen >= 0])}
        out = np.full(last_seen.shape, UNEXPLORED_CODE, np.uint8)
        for age, code in codes.items():
            out[(last_seen >= 0) & (t - last_seen == age)] = code
        return out
