"""The batched torch environment: ``reset(seed)`` and ``step(actions)`` over ``B`` worlds.

Shapes, with ``B`` environments, ``U`` agents, ``N`` the map side and ``l``
the pheromone window side:

* observation ``dict``:
    - ``grid`` uint8 [B, U, 3, N, N]: per agent, channel 0 the obstacle map
      ``M_o`` (0 free, 127 unknown, 255 obstacle), channel 1 the exploration
      map ``M_e`` (255 unexplored, else ``round(250 * mark / mark_max)``),
      channel 2 the position history (255 now, 170 one step ago, 85 two).
    - ``pheromone`` float32 [B, U, l, l]: the pheromone window ``O_ph``.
    - ``state`` uint8 [B, 4, N, N]: the global state for a centralised
      critic: union of all agents' ``M_o`` and ``M_e`` (same codes), agent
      cells (255), and the pheromone field as ``round(255 * P / P_max)``.
* actions: integer [B, U] in 0..3 (left, up, right, down).
* reward: float32 [B, U]; terminated, truncated: bool [B].

The observation tensors are the simulator's own buffers, rewritten in place
by the next step: clone what you keep.

**Auto-reset** (``autoreset=True``, the default): an environment that
terminates or truncates is reset inside the same ``step``; the returned
observation is the first of its new episode, and ``info["final"]`` holds
the last observation of the finished episode (only for those environments).
With ``autoreset=False`` finished environments freeze: they stop changing,
their rewards are 0 and they stay ``terminated``/``truncated`` until ``reset``.
"""

from __future__ import annotations

import functools

from collections.abc import Callable, Sequence

import numpy as np
import torch

from piloc.plugin_api import CommStrategy
from piloc.sim import hashing
from piloc.sim import kernels as K
from piloc.sim.config import WorldConfig
from piloc.sim.simulator import Simulator, range_limit

OBSERVATION_KEYS = ("grid", "pheromone", "state")


def within_range(positions: torch.Tensor, comm_range: float) -> torch.Tensor:
    """bool [B, U, U]: True where agents i != j are within Euclidean ``comm_range`` cells.

    Args:
        positions: int32 [B, U, 2] agent cells.
    """
    # Integer squared distances against floor(c^2): the same test as
    # distance <= c, in a few integer tensor operations.
    delta = positions[:, :, None, :] - positions[:, None, :, :]
    distance_sq = (delta * delta).sum(-1, dtype=torch.int32)
    linked = distance_sq <= range_limit(comm_range)
    linked &= _off_diagonal(positions.shape[1], positions.device)
    return linked


def range_links(positions: torch.Tensor, comm_range: float) -> torch.Tensor:
    """uint8 [B, U, U]: :func:`within_range` as the link mask the simulator reads."""
    return within_range(positions, comm_range).view(torch.uint8)


@functools.lru_cache(maxsize=None)
def _off_diagonal(agents: int, device) -> torch.Tensor:
    """bool [U, U], True off the diagonal (cached: it is the same every step)."""
    return ~torch.eye(agents, dtype=torch.bool, device=device)


class RangeComm:
    """The default comm strategy: single-hop links between agents within ``comm_range``."""

    def __init__(self, comm_range: float, map_size: int):
        self.comm_range = comm_range
        self.range_links = comm_range  # links() is the range graph: the step kernel may build it
        self.message_bytes = 5 * map_size**2

    def links(self, positions: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        return range_links(positions, self.comm_range)

    def cost(self, links: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return CommStrategy.cost(self, links)


# Costs that charge message_bytes for each off-diagonal nonzero link: the step
# kernel counts those links itself, so PilocEnv.step does not call them.
_ONE_MESSAGE_PER_LINK = (RangeComm.cost, CommStrategy.cost)


def spec_reward(quantities: dict[str, torch.Tensor]) -> torch.Tensor:
    """float32 [B, U]: SPEC's r_e + r_re + r_co + r_ph with the paper's weights."""
    explore = 0.5 * quantities["newly_revealed"].to(torch.float32)
    reexplore = torch.where(quantities["found_by_agent"] > 0, 0.1, 0.01 * quantities["reexplore_sum"] - 1.0)
    collision = -3.0 * quantities["collided"].to(torch.float32)
    before, now = quantities["pheromone_sum_before"], quantities["pheromone_sum"]
    drop = before - now
    # drop / before is inf or nan where before == 0; where() keeps 0 there.
    relative = torch.where(before > 0, drop / before, 0.0)
    pheromone = 0.1 * relative + 0.1 * drop
    return explore + reexplore + collision + pheromone


def seeds_for(seed, batch_size: int) -> torch.Tensor:
    """int32 [B] per-environment seeds (uint32 bits) from an int or a sequence of B ints."""
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        values = [hashing.env_seed(int(seed), b) for b in range(batch_size)]
    else:
        values = [int(s) for s in (seed.tolist() if hasattr(seed, "tolist") else seed)]
        if len(values) != batch_size:
            raise ValueError(f"seed must be an int or {batch_size} per-environment ints, got {len(values)}")
        bad = [v for v in values if not 0 <= v <= hashing.MASK32]
        if bad:
            raise ValueError(f"per-environment seeds must lie in 0..2**32-1, got {bad[0]}")
    return torch.tensor([hashing.to_int32(v) for v in values], dtype=torch.int32)


class PilocEnv:
    """``B`` PILOC environments behind a batched torch API.

    Args:
        config: world settings (``WorldConfig``).
        maps: bool-like [M, N, N] pool of maps, or a ``MapSet``.
        batch_size: ``B``.
        autoreset: reset finished environments inside ``step`` (see module doc).
        comm: an object with ``links(positions int32 [B,U,2], step int32 [B]) ->
            uint8 [B,U,U]`` and ``cost(links) -> (messages [B], bytes [B])``
            (a :class:`~piloc.plugin_api.CommStrategy`); default :class:`RangeComm`.
        reward_fn: ``quantities -> float32 [B, U]``; default: SPEC's reward.
        planner: optional :class:`~piloc.plugin_api.FallbackPlanner` that may
            replace the policy's actions before each step.
        observers: objects with ``on_episode_end(EpisodeBatch)``, told after
            every step in which an episode ended.
        backend: Taichi backend, "cpu", "cuda" or "vulkan".
        threads: Taichi CPU threads (results do not depend on it).

    Built from an experiment config by :func:`piloc.build.make_env`, which
    picks the comm strategy, reward terms and planner from plugins.
    """

    def __init__(self, config: WorldConfig | None = None, maps=None, batch_size: int = 1, *,
                 autoreset: bool = True, comm=None, reward_fn: Callable | None = None, planner=None,
                 observers: Sequence = (), backend: str = "cpu", threads: int | None = None):
        self.config = (config or WorldConfig()).validate()
        names = None
        if maps is None:
            from piloc.maps import load_dungeon

            maps = load_dungeon("train", self.config.map_size)
        if hasattr(maps, "grids"):
            maps, names = maps.grids, maps.names
        self.sim = Simulator(self.config, maps, batch_size, backend=backend, threads=threads, map_names=names)
        self.batch_size, self.n_agents = self.sim.batch_size, self.config.n_agents
        self.device = self.sim.device
        self.autoreset = autoreset
        self.comm = comm or RangeComm(self.config.comm_range, self.config.map_size)
        self.reward_fn = reward_fn or spec_reward
        self.planner = planner
        self.observers = list(observers)
        B = self.batch_size
        self._all = torch.ones(B, dtype=torch.uint8, device=self.device)
        self.active = self._all.clone()
        self.episode_return = torch.zeros(B, self.n_agents, dtype=torch.float32, device=self.device)
        self.episode_messages = torch.zeros(B, dtype=torch.float32, device=self.device)
        self.episode_bytes = torch.zeros(B, dtype=torch.float32, device=self.device)
        self.observation = {"grid": self.sim.grid, "pheromone": self.sim.window, "state": self.sim.state}
        if not self.config.pheromone_observation:
            # The ablation removes the mechanism from what agents see.
            del self.observation["pheromone"]
        self._needs_reset = True

    # ------------------------------------------------------------------ API
    def reset(self, seed=0, map_ids=None) -> dict[str, torch.Tensor]:
        """Start a new episode in every environment.

        Args:
            seed: an int (environment b gets ``hashing.env_seed(seed, b)``) or
                B per-environment seeds; an environment's trajectory depends
                only on its own seed, not on its batch position.
            map_ids: optional B indices into the map pool for this episode;
                later episodes draw their maps from the seed.
        Returns:
            the observation dict (live buffers).
        """
        B = self.batch_size
        self.sim.set_seeds(seeds_for(seed, B).to(self.device), self._all)
        override = None
        if map_ids is not None:
            override = torch.as_tensor(np.asarray(map_ids), dtype=torch.int32)
            if override.shape != (B,):
                raise ValueError(f"map_ids must have shape ({B},), got {tuple(override.shape)}")
            if bool(((override < 0) | (override >= self.sim.n_maps)).any()):
                raise ValueError(f"map_ids must lie in 0..{self.sim.n_maps - 1}")
            override = override.to(self.device)
        self._reset_masked(self._all, override)
        self.active.fill_(1)
        self.episode_return.zero_()
        self.episode_messages.zero_()
        self.episode_bytes.zero_()
        self._needs_reset = False
        return self.observation

    def step(self, actions: torch.Tensor):
        """Advance every environment one step.

        Args:
            actions: integer tensor [B, U] with values 0..3.
        Returns:
            ``(observation, reward float32 [B, U], terminated bool [B],
            truncated bool [B], info)``. ``info`` has ``targets_found``
            int32 [B], ``messages`` and ``bytes`` float32 [B] (this step's
            map exchange), ``fallback`` bool [B, U] when a planner is set
            (agents it drove this step) and, when an episode ended,
            ``final``: a dict with ``env_ids`` int64 [D], ``observation``
            (each tensor [D, ...]), ``episode_return`` float32 [D, U],
            ``episode_length`` int32 [D], ``targets_found`` int32 [D],
            ``messages`` and ``bytes`` float32 [D] (episode totals).
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        actions = self._check_actions(actions)
        sim = self.sim
        mask = self.active
        info = {}
        if self.planner is not None:
            actions = self._call_plugin("fallback planner", "override", self.planner.override, actions)
            info["fallback"] = self.planner.active()
        sim.spec_reward = self.reward_fn is spec_reward  # then the kernel computes it
        in_range = getattr(self.comm, "range_links", None)
        if in_range is not None:
            # The strategy's links are exactly the range graph: one fused kernel.
            links = sim.step_in_range(actions, mask, float(in_range))
        else:
            sim.move(actions, mask)
            links = self._links()
            sim.sense_and_observe(links, mask)
        if type(self.comm).cost in _ONE_MESSAGE_PER_LINK:
            # The kernel counted the links it merged along.
            messages = sim.link_count.to(torch.float32)
            sent_bytes = messages * float(self.comm.message_bytes)
        else:
            messages, sent_bytes = self._call_plugin("comm strategy", "cost", self.comm.cost, links)
        if sim.spec_reward:
            reward = sim.reward.clone()  # computed by the step kernel, as spec_reward would
        else:
            reward = self.reward_fn(sim.quantities())
        # With auto-reset every environment steps every time; otherwise the
        # ones whose episode ended stand still and count nothing.
        some_stopped = not self.autoreset
        if some_stopped:
            stepped = mask.to(torch.float32)
            messages, sent_bytes, reward = messages * stepped, sent_bytes * stepped, reward * stepped[:, None]
        self.episode_messages += messages
        self.episode_bytes += sent_bytes
        self.episode_return += reward
        found = sim.targets_found.clone()
        end = sim.episode_end  # set by the kernel against config.max_steps
        terminated, truncated = end == K.END_TERMINATED, end == K.END_TRUNCATED
        info.update(targets_found=found, messages=messages, bytes=sent_bytes)
        done = end != K.END_RUNNING
        if some_stopped:
            done &= mask != 0
        if bool(done.any()):
            ids = done.nonzero().squeeze(1)
            info["final"] = {
                "env_ids": ids,
                "observation": {key: value.index_select(0, ids) for key, value in self.observation.items()},
                "episode_return": self.episode_return[ids].clone(),
                "episode_length": sim.step_count[ids].clone(),
                "targets_found": found[ids].clone(),
                "messages": self.episode_messages[ids].clone(),
                "bytes": self.episode_bytes[ids].clone(),
            }
            self._tell_observers(info["final"])
            if self.autoreset:
                done_mask = done.to(torch.uint8)
                sim.next_episode(done_mask)
                self._reset_masked(done_mask, None)
                self.episode_return[ids] = 0
                self.episode_messages[ids] = 0
                self.episode_bytes[ids] = 0
            else:
                self.active[ids] = 0
        return self.observation, reward, terminated, truncated, info

    # -------------------------------------------------------------- helpers
    def _call_plugin(self, role: str, method: str, function, *args):
        try:
            return function(*args)
        except Exception as error:  # noqa: BLE001 - re-raised naming the plugin
            from piloc.plugin_api import PluginError

            owner = getattr(self, "plugin_names", {}).get(role, type(function.__self__).__name__)
            raise PluginError(f"{role} {owner!r} raised in {method}(): {error}") from error

    def _links(self) -> torch.Tensor:
        links = self._call_plugin("comm strategy", "links", self.comm.links, self.sim.positions, self.sim.step_count)
        expected = (self.batch_size, self.n_agents, self.n_agents)
        if not isinstance(links, torch.Tensor) or tuple(links.shape) != expected or links.dtype != torch.uint8:
            from piloc.plugin_api import PluginError

            got = f"{links.dtype} {tuple(links.shape)}" if isinstance(links, torch.Tensor) else type(links).__name__
            owner = getattr(self, "plugin_names", {}).get("comm strategy", type(self.comm).__name__)
            raise PluginError(f"comm strategy {owner!r}: links() must return uint8 of shape {expected}, got {got}")
        return links.contiguous()

    def _reset_masked(self, mask: torch.Tensor, override) -> None:
        self.sim.reset(mask, override)
        in_range = getattr(self.comm, "range_links", None)
        if in_range is not None:
            self.sim.sense_in_range(mask, float(in_range))  # the kernel builds the range links
        else:
            self.sim.sense_and_observe(self._links(), mask, stepping=False)
        if self.planner is not None:
            self._call_plugin("fallback planner", "reset", self.planner.reset, mask)

    def _tell_observers(self, final: dict) -> None:
        if not self.observers:
            return
        from piloc.plugin_api import EpisodeBatch

        batch = EpisodeBatch(
            env_ids=final["env_ids"], episode_return=final["episode_return"],
            episode_length=final["episode_length"], targets_found=final["targets_found"],
            success=final["targets_found"] == self.config.n_targets,
            messages=final["messages"], bytes=final["bytes"],
        )
        for observer in self.observers:
            if hasattr(observer, "on_episode_end"):
                self._call_plugin("observer", "on_episode_end", observer.on_episode_end, batch)

    def _check_actions(self, actions) -> torch.Tensor:
        expected = (self.batch_size, self.n_agents)
        if not isinstance(actions, torch.Tensor):
            actions = torch.as_tensor(np.asarray(actions))
        if actions.dtype.is_floating_point or actions.dtype.is_complex or actions.dtype == torch.bool:
            raise ValueError(f"actions must be an integer tensor of shape {expected}, got dtype {actions.dtype}")
        if tuple(actions.shape) != expected:
            raise ValueError(f"actions must have shape {expected} (envs, agents), got {tuple(actions.shape)}")
        lowest, highest = torch.aminmax(actions)  # one pass, not three
        if int(lowest) < 0 or int(highest) > 3:
            bad = actions[(actions < 0) | (actions > 3)][0].item()
            raise ValueError(f"actions must be in 0..3 (left, up, right, down), got {bad}")
        return actions.to(device=self.device, dtype=torch.int32).contiguous()
