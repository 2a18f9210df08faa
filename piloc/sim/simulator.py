"""The data-oriented simulator: batched state in torch tensors, stepped by Taichi kernels.

:class:`Simulator` owns every tensor of ``B`` worlds and knows the order of
the kernels; it makes no choices. Which agents talk (the link mask), what a
reward is and what the agents do come from the caller (``piloc.env``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from piloc.sim import kernels as K
from piloc.sim import reward as R
from piloc.sim.backend import compiled, start_taichi
from piloc.sim.config import WorldConfig
from piloc.sim.grids import as_bool
from piloc.sim.launch import BoundKernel
from piloc.sim.los import sight_masks, sight_table


def prepare_map_pool(maps: np.ndarray, config: WorldConfig, names=None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a stack of maps against the config and index their free cells.

    Args:
        maps: bool-like [M, N, N], nonzero where a cell is free.
        names: optional M names used in error messages.
    Returns:
        ``pool`` uint8 [M, N, N]; ``free_cells`` int32 [M, 1 + F]: the count
        of free cells, then their flat indices in row-major order; and
        ``seeable_cells`` int32 [M, 1 + S], the same for the cells that can
        ever be in view: free cells and obstacles with a free 8-neighbour.
    Raises:
        ValueError naming the first map that is the wrong size, has no free
        cell, or has fewer free cells than agents plus targets.
    """
    maps = np.asarray(maps)
    if maps.ndim == 2:
        maps = maps[None]
    n = config.map_size
    if maps.ndim != 3 or len(maps) == 0:
        raise ValueError(f"maps must be a non-empty [M, {n}, {n}] array of free cells, got shape {maps.shape}")
    names = list(names) if names is not None else [f"map #{i}" for i in range(len(maps))]
    if maps.shape[1:] != (n, n):
        raise ValueError(
            f"{names[0]} is {maps.shape[1]}x{maps.shape[2]} but world.map_size={n}; "
            f"every map in a batch must be {n}x{n}"
        )
    for i in range(len(maps)):  # NaN and other non-0/1 values are refused, not read as free
        as_bool(maps[i], names[i])
    free = maps != 0
    counts = free.reshape(len(free), -1).sum(axis=1)
    needed = config.n_agents + config.n_targets
    for i, count in enumerate(counts):
        if count == 0:
            raise ValueError(f"{names[i]} has no free cell")
        if count < needed:
            raise ValueError(
                f"{names[i]} has {count} free cells, fewer than n_agents + n_targets = {needed}"
            )
    padded = np.pad(free, ((0, 0), (1, 1), (1, 1)))
    near_free = np.zeros_like(free)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near_free |= padded[:, 1 + dy : 1 + dy + n, 1 + dx : 1 + dx + n]
    seeable = free | near_free
    return free.astype(np.uint8), _cell_lists(free), _cell_lists(seeable)


def _cell_lists(masks: np.ndarray) -> np.ndarray:
    """int32 [M, 1 + max count]: per mask, the count of set cells, then their flat indices."""
    flat = masks.reshape(len(masks), -1)
    counts = flat.sum(axis=1)
    lists = np.zeros((len(masks), 1 + int(counts.max())), dtype=np.int32)
    for i, row in enumerate(flat):
        cells = np.flatnonzero(row)
        lists[i, 0] = len(cells)
        lists[i, 1 : 1 + len(cells)] = cells
    return lists


def pack_sight(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The line-of-sight table in the kernels' packed layout: ``sight`` and ``sight_index``."""
    table = sight_table(float(radius))
    k, longest = table.rays.shape[:2]
    packed = np.zeros((k, 3 + 2 * longest), dtype=np.int32)
    packed[:, 0] = table.ray_lengths
    packed[:, 1:3] = table.offsets
    packed[:, 3:] = table.rays.reshape(k, -1)
    return packed, table.index.copy()


def mark_code_table(config: WorldConfig) -> np.ndarray:
    """uint8 [A+1]: the observation code of a cell last seen ``age`` steps ago.

    ``A`` is the first age whose mark is saturated; older cells share its code.
    Built with the reference's own formula, so kernels and reference agree.
    """
    from piloc.sim.reference import mark_code

    oldest = int(np.ceil(config.time_mark_max / config.time_mark_rate)) + 1
    return np.asarray([mark_code(age, config) for age in range(oldest + 1)], dtype=np.uint8)


def range_limit(comm_range: float) -> int:
    """The largest squared cell distance within ``comm_range``: floor(c^2), capped at int32."""
    square = comm_range * comm_range
    return 2**31 - 1 if square >= 2**31 - 1 else math.floor(square)


# Settings the kernels do not bake in; worlds differing only in these share kernels.
_NOT_COMPILED_IN = ("max_steps", "comm_range")


def compiled_kernels(config: WorldConfig):
    """The kernels for ``config``'s shape, built once per process and shape."""
    key = tuple((f.name, getattr(config, f.name)) for f in dataclasses.fields(config)
                if f.name not in _NOT_COMPILED_IN)

    def build():
        sight, sight_index = pack_sight(config.view_radius)
        return K.build_kernels(config, sight, sight_index, mark_code_table(config),
                               sight_masks(float(config.view_radius)))

    return compiled("simulator", key, build)


class Simulator:
    """``B`` PILOC worlds stepped together.

    Args:
        config: world settings.
        maps: bool-like [M, N, N] pool of maps; each episode draws one.
        batch_size: number of environments ``B``.
        backend: Taichi backend, "cpu", "cuda" or "vulkan".
        threads: Taichi CPU threads (results do not depend on it).
        map_names: optional names of the maps, for error messages.

    State tensors (all on ``self.device``; layouts in ``piloc.sim.kernels``):
        ``env_info`` int32 [B, 8], ``agent_ints`` int32 [B, U, 5],
        ``agent_floats`` float32 [B, U, 3], ``history`` int32 [B, U, H, 2],
        ``targets`` int32 [B, G, 3], ``known`` uint8 [B, U, N, N]
        (0 unknown, 1 free, 2 obstacle), ``last_seen`` int16 [B, U, N, N]
        (-1 never), ``pheromone`` float32 [B, N, N], ``pheromone_cells`` int32
        [B, 1 + F]: the count of cells with nonzero pheromone, then their flat
        indices in the order they were first scented; ``live_words`` int32
        [B, U + 1, 1 + ceil(N*N/8)] and ``live_flags`` uint8 [B, U + 1, ceil(N*N/8)]:
        per time-mark plane, the words holding a mark (see the kernels).
    Observation tensors, rewritten in place by every step:
        ``grid`` uint8 [B, U, 3, N, N], ``window`` float32 [B, U, l, l],
        ``state`` uint8 [B, 4, N, N] (see docs/explanation/environment.md).
    """

    def __init__(self, config: WorldConfig, maps, batch_size: int, backend: str = "cpu",
                 threads: int | None = None, map_names=None):
        self.config = config.validate()
        if not isinstance(batch_size, (int, np.integer)) or isinstance(batch_size, bool) or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r} must be a positive integer")
        self.device = start_taichi(backend, threads)
        self.batch_size = B = int(batch_size)
        U, G, N, H = config.n_agents, config.n_targets, config.map_size, config.history_length
        pool, free_cells, seeable_cells = prepare_map_pool(maps, config, map_names)
        device = self.device

        def tensor(array):
            return torch.from_numpy(np.ascontiguousarray(array)).to(device)

        self._tensors: dict[str, torch.Tensor] = {}
        self._tensors.update(pool=tensor(pool), free_cells=tensor(free_cells), seeable_cells=tensor(seeable_cells))
        self.n_maps = len(pool)

        # Every tensor a kernel holds by address lives here, read through read-only
        # attributes (see BOUND_TENSORS): rebinding one would leave the kernels on the old storage.
        t = self._tensors

        def zeros(*shape, dtype=torch.int32):
            return torch.zeros(shape, dtype=dtype, device=device)

        t["env_info"] = zeros(B, 8)
        t["agent_ints"] = zeros(B, U, 5)
        t["agent_floats"] = zeros(B, U, 3, dtype=torch.float32)
        t["history"] = zeros(B, U, H, 2)
        t["targets"] = zeros(B, G, 3)
        t["known"] = zeros(B, U, N, N, dtype=torch.uint8)
        t["last_seen"] = torch.full((B, U, N, N), -1, dtype=torch.int16, device=device)
        t["pheromone"] = zeros(B, N, N, dtype=torch.float32)
        # Cells with pheromone, listed so that evaporation visits only them.
        t["pheromone_cells"] = zeros(B, free_cells.shape[1])
        t["grid"] = zeros(B, U, 3, N, N, dtype=torch.uint8)
        t["window"] = zeros(B, U, config.window, config.window, dtype=torch.float32)
        t["state"] = zeros(B, 4, N, N, dtype=torch.uint8)
        # Per mark plane (agent i is plane i, the global state plane U): the
        # count, then the 8-cell words it has written a code below 255 to this
        # episode, in the order first written; and a flag per word. Aging
        # visits only these words (piloc.sim.kernels).
        words = -(-N * N // 8)
        t["live_words"] = zeros(B, U + 1, 1 + words)
        t["live_flags"] = zeros(B, U + 1, words, dtype=torch.uint8)
        # The fused reward terms of the last step (piloc.sim.reward), computed inside
        # the step kernel from the packed coefficients when any term is present.
        t["reward"] = zeros(B, U, dtype=torch.float32)
        self._reward_coefficients = torch.zeros(R.COEFFICIENTS, dtype=torch.float32, device=device)
        self._fused_reward = False
        self._no_override = torch.full((B,), -1, dtype=torch.int32, device=device)
        self._no_actions = torch.zeros((B, U), dtype=torch.int32, device=device)
        self._all = torch.ones(B, dtype=torch.uint8, device=device)

        self.kernels = compiled_kernels(config)
        # Flat views of the per-cell arrays, the layout the kernels index by hand.
        self._flat = {name: getattr(self, name).view(-1)
                      for name in ("pool", "known", "last_seen", "pheromone", "grid", "state")}
        # 64-bit views for aging time marks eight at a time and for blanking
        # planes at a reset; a stand-in when planes do not start on 8-byte
        # boundaries (the kernels then go bytewise).
        for name in ("grid", "state", "known", "last_seen", "pheromone"):
            words = self._flat[name].view(torch.int64) if (N * N) % 8 == 0 else zeros(1, dtype=torch.int64)
            self._flat[name + "_words"] = words

        # Each kernel with the state bound once; only the listed arguments vary per call.
        f = self._flat
        mask = torch.ones(B, dtype=torch.uint8, device=device)
        self._reset = BoundKernel(self.kernels.reset, [
            mask, self._no_override, f["pool"], self.free_cells, self.env_info, self.agent_ints,
            self.agent_floats, self.history, self.targets, f["known"], f["last_seen"], f["pheromone"],
            self.pheromone_cells, f["grid"], f["state"], self.live_words, self.live_flags, f["known_words"],
            f["last_seen_words"], f["pheromone_words"], f["grid_words"], f["state_words"]], varying=(0, 1))
        self._tensors["links"] = zeros(B, U, U, dtype=torch.uint8)
        self._step = BoundKernel(self.kernels.step, [
            zeros(B, U), mask, 0, 0, 0, self.links, f["pool"], self.env_info, self.seeable_cells,
            self.agent_ints, self.agent_floats, self.history, self.targets, f["known"], f["last_seen"],
            f["pheromone"], self.pheromone_cells, self.window, f["grid"], f["state"], f["grid_words"],
            f["state_words"], self.live_words, self.live_flags, self.reward, self._reward_coefficients],
            varying=(0, 1, 2, 3, 4, 5))
        self._range_graph = zeros(B, U, U, dtype=torch.uint8)

    @property
    def kernel_seconds(self) -> float:
        """Wall time this simulator's kernels have taken since it was built, in seconds.

        Each launch is timed from call to return. On the CPU a launch returns
        when its kernel is done, so this is the simulator's own compute (what
        ``piloc bench sim`` reports as the Taichi step); on a GPU launches are
        asynchronous and it counts only what the launch calls wait for.
        """
        return self._reset.seconds + self._step.seconds

    # ----------------------------------------------------------------- rules
    def set_reward(self, coefficients) -> None:
        """The fused reward terms the step kernel computes into :attr:`reward`.

        Args:
            coefficients: a packed float32 vector (``piloc.sim.reward.pack``);
                with no term present the kernel computes no reward (``reward`` stays 0).
        """
        values = torch.as_tensor(coefficients, dtype=torch.float32)
        if tuple(values.shape) != (R.COEFFICIENTS,):
            raise ValueError(f"reward coefficients must be float32 [{R.COEFFICIENTS}], got {tuple(values.shape)}")
        self._reward_coefficients.copy_(values)  # in place: the step kernel holds its address
        self._fused_reward = not R.is_empty(values)

    @property
    def computes_reward(self) -> bool:
        """Whether the step kernel computes fused reward terms into :attr:`reward`."""
        return self._fused_reward

    @property
    def reward_coefficients(self) -> torch.Tensor:
        """float32 [COEFFICIENTS], the packed fused reward terms (a copy; set with :meth:`set_reward`)."""
        return self._reward_coefficients.clone()

    def range_graph(self, comm_range: float) -> torch.Tensor:
        """uint8 [B, U, U]: 1 where agents i != j are within Euclidean ``comm_range`` cells now.

        Computed by the step kernel's range-link phase (the engine's one
        definition of the range graph; the numpy reference has the other).
        The tensor is rewritten by the next call: clone what you keep.
        """
        self._step(self._no_actions, self._all, K.PHASE_RANGE_LINKS, range_limit(comm_range), 0, self._range_graph)
        return self._range_graph

    # ------------------------------------------------------------ exact resume
    def state_dict(self) -> dict[str, torch.Tensor]:
        """Copies of every per-environment state tensor (:data:`STATE_TENSORS`) and the reward terms."""
        state = {name: self._tensors[name].clone() for name in STATE_TENSORS}
        state["reward_coefficients"] = self._reward_coefficients.clone()
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict` in place (the kernels keep their bindings).

        Raises:
            ValueError: naming a missing tensor, or one whose shape does not fit this simulator.
        """
        missing = [name for name in STATE_TENSORS if name not in state]
        if missing:
            raise ValueError(f"simulator state has no {', '.join(map(repr, missing))}: it was saved by an older "
                             "piloc or for another simulator")
        for name in STATE_TENSORS:
            target, value = self._tensors[name], state[name]
            if tuple(value.shape) != tuple(target.shape) or value.dtype != target.dtype:
                raise ValueError(f"simulator state {name!r} is {value.dtype} {tuple(value.shape)}, this simulator "
                                 f"holds {target.dtype} {tuple(target.shape)}; was the world config changed?")
        for name in STATE_TENSORS:
            self._tensors[name].copy_(state[name])
        if "reward_coefficients" in state:
            self.set_reward(state["reward_coefficients"])

    # ----------------------------------------------------------------- views
    @property
    def positions(self) -> torch.Tensor:
        """int32 [B, U, 2] agent cells (row, col); a view."""
        return self.agent_ints[..., K.AGENT_ROW : K.AGENT_COL + 1]

    @property
    def step_count(self) -> torch.Tensor:
        """int32 [B] steps taken in the current episode."""
        return self.env_info[:, K.ENV_T]

    @property
    def targets_found(self) -> torch.Tensor:
        """int32 [B] targets found so far this episode (a view, counted by the last step)."""
        return self.env_info[:, K.ENV_FOUND]

    @property
    def episode_end(self) -> torch.Tensor:
        """int32 [B] how the last step left each episode (a view): ``kernels.END_RUNNING``
        (0), ``END_TERMINATED`` (1, every target found) or ``END_TRUNCATED`` (2, the
        step count reached ``config.max_steps`` with targets left)."""
        return self.env_info[:, K.ENV_END]

    @property
    def link_count(self) -> torch.Tensor:
        """int32 [B] links (off-diagonal, nonzero) of the last map exchange (a view)."""
        return self.env_info[:, K.ENV_LINKS]

    def quantities(self) -> dict[str, torch.Tensor]:
        """What the last step measured per agent, for reward terms (views, [B, U]).

        ``collided`` int32 (1 when the move was blocked), ``newly_revealed``
        int32 (n_e), ``found_by_agent`` int32 (targets this agent saw found),
        ``reexplore_sum`` float32 (sum of 1 + v_m / mark_max over passable cells
        in view), ``pheromone_sum`` / ``pheromone_sum_before`` float32 (I and I');
        ``positions`` and ``positions_before`` int32 [B, U, 2], each agent's cell
        after and before the step's move (equal right after a reset).
        """
        return {
            "collided": self.agent_ints[..., K.AGENT_COLLIDED],
            "newly_revealed": self.agent_ints[..., K.AGENT_REVEALED],
            "found_by_agent": self.agent_ints[..., K.AGENT_FOUND],
            "reexplore_sum": self.agent_floats[..., K.AGENT_REEXPLORE],
            "pheromone_sum": self.agent_floats[..., K.AGENT_PHEROMONE],
            "pheromone_sum_before": self.agent_floats[..., K.AGENT_PHEROMONE_BEFORE],
            "positions": self.positions,
            "positions_before": self.history[:, :, 1],
        }

    # --------------------------------------------------------------- phases
    def set_seeds(self, env_seeds: torch.Tensor, mask: torch.Tensor) -> None:
        """Give masked environments new seeds and restart their episode count."""
        keep = mask == 0
        self.env_info[:, K.ENV_SEED] = torch.where(keep, self.env_info[:, K.ENV_SEED], env_seeds.to(torch.int32))
        self.env_info[:, K.ENV_EPISODE] = torch.where(keep, self.env_info[:, K.ENV_EPISODE], 0)

    def next_episode(self, mask: torch.Tensor) -> None:
        self.env_info[:, K.ENV_EPISODE] += mask.to(torch.int32)

    def scenario(self, b: int) -> tuple[int, int]:
        """Environment b's current episode as (seed, episode number): what its draws hash."""
        return int(self.env_info[b, K.ENV_SEED]), int(self.env_info[b, K.ENV_EPISODE])

    def queue_scenario(self, b: int, seed: int, episode: int) -> None:
        """Make environment b's next :meth:`next_episode` and reset play episode ``episode`` of ``seed``."""
        self.env_info[b, K.ENV_SEED] = seed
        self.env_info[b, K.ENV_EPISODE] = episode - 1  # next_episode counts one on first

    def reset(self, mask: torch.Tensor, map_override: torch.Tensor | None = None) -> None:
        """Place agents and targets in the masked environments; blank their observations.

        Args:
            mask: uint8 [B], nonzero for environments to reset.
            map_override: int32 [B] map ids, -1 to draw one from the seed.
        Call :meth:`sense_and_observe` with ``stepping=False`` next.
        """
        override = self._no_override if map_override is None else map_override
        self._reset(mask, override)

    def move(self, actions: torch.Tensor, mask: torch.Tensor) -> None:
        """Phases 1 and 2: agent moves, target walk, trails, pheromone deposit.

        Args:
            actions: int32 [B, U] in 0..3 (validated by the caller).
            mask: uint8 [B], nonzero for environments that step.
        """
        self._step(actions, mask, K.PHASE_MOVE, 0, 0, self.links)

    def step_in_range(self, actions: torch.Tensor, mask: torch.Tensor, comm_range: float) -> torch.Tensor:
        """:meth:`move`, range links and :meth:`sense_and_observe` in one kernel launch.

        The same world as ``move``, then ``sense_and_observe`` with
        :meth:`range_graph` ``(comm_range)``, in one task per
        environment (its cells stay in cache from the move to the last time
        mark, and no link mask is built in between).

        Returns:
            uint8 [B, U, U] the links used (``self.links``, rewritten each call).
        """
        phases = K.PHASE_MOVE | K.PHASE_RANGE_LINKS | K.PHASE_SENSE | self._stepping_phases()
        self._step(actions, mask, phases, range_limit(comm_range), self.config.max_steps, self.links)
        return self.links

    def sense_and_observe(self, links: torch.Tensor, mask: torch.Tensor, stepping: bool = True) -> None:
        """Phases 3 to 5: sensing, map exchange over ``links``, evaporation, observations.

        Args:
            links: uint8 [B, U, U]; ``links[b, i, j]`` nonzero means agent i
                receives j's pre-exchange maps this step (the diagonal is ignored).
            mask: uint8 [B], nonzero for environments to update.
            stepping: False right after a reset: targets are not found and
                the fresh pheromone field does not evaporate.
        """
        phases = K.PHASE_SENSE | (self._stepping_phases() if stepping else 0)
        self._step(self._no_actions, mask, phases, 0, self.config.max_steps, links)

    def sense_in_range(self, mask: torch.Tensor, comm_range: float, stepping: bool = False) -> torch.Tensor:
        """:meth:`sense_and_observe` with the range graph as links, built by the kernel.

        Used right after a reset (``stepping=False``) when the comm strategy's
        links are the range graph: one launch, no link mask built in torch.
        Returns ``self.links`` (rows of the masked environments rewritten).
        """
        phases = K.PHASE_RANGE_LINKS | K.PHASE_SENSE | (self._stepping_phases() if stepping else 0)
        self._step(self._no_actions, mask, phases, range_limit(comm_range), self.config.max_steps, self.links)
        return self.links

    def _stepping_phases(self) -> int:
        return K.PHASE_STEPPING | (K.PHASE_FUSED_REWARD if self._fused_reward else 0)


#: Per-environment state: everything :meth:`Simulator.state_dict` saves.
STATE_TENSORS = ("env_info", "agent_ints", "agent_floats", "history", "targets", "known", "last_seen", "pheromone",
                 "pheromone_cells", "grid", "window", "state", "live_words", "live_flags", "reward", "links")
#: Every tensor the kernels hold by address: the state and the map pool.
BOUND_TENSORS = STATE_TENSORS + ("pool", "free_cells", "seeable_cells")


def _read_only(name: str) -> property:
    def get(self):
        return self._tensors[name]

    def refuse(self, value):
        raise AttributeError(
            f"Simulator.{name} is bound to the step kernels by address and cannot be replaced; "
            f"write into it in place instead (sim.{name}.copy_(...) or sim.{name}[...] = ...)"
        )

    return property(get, refuse, doc=f"The ``{name}`` tensor (read-only attribute; write in place).")


for _name in BOUND_TENSORS:
    setattr(Simulator, _name, _read_only(_name))
