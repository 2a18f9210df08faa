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
    - ``goal_hint`` float32 [B, U, 4], only when the env was built with a
      :class:`~piloc.env.goal_hint.GoalHint` (a model that reads it): the
      Frontier planner's next move for each agent, one-hot, zeros without a goal.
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

from collections.abc import Sequence

import numpy as np
import torch

from piloc.contract import checks as plugin_checks
from piloc.contract.api import CommStrategy, FallbackPlanner, PluginError, RewardTerm
from piloc.sim import hashing
from piloc.sim import kernels as K
from piloc.sim import reward as fused_reward
from piloc.sim.simulator import Simulator

#: Every entry an observation can hold, in a fixed order. "pheromone" is absent
#: in the -ph ablation and "goal_hint" present only when the env plans it
#: (piloc.env.goal_hint); "state" is the critic's global state.
OBSERVATION_KEYS = ("grid", "pheromone", "state", "goal_hint")
#: The entries one agent sees (the decentralised actor's inputs).
AGENT_OBSERVATION_KEYS = ("grid", "pheromone", "goal_hint")


def seeds_for(seed, batch_size: int) -> torch.Tensor:
    """int32 [B] per-environment seeds (uint32 bits) from an int or a sequence of B ints."""
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        if not 0 <= int(seed) < 2**64:
            # Negative seeds would alias large ones (seed & 2**64-1); the PettingZoo wrapper refuses them too.
            raise ValueError(f"seed={int(seed)} is not allowed; give an int in 0..2**64-1 or {batch_size} "
                             "per-environment ints in 0..2**32-1")
        values = [hashing.env_seed(int(seed), b) for b in range(batch_size)]
    else:
        values = [int(s) for s in (seed.tolist() if hasattr(seed, "tolist") else seed)]
        if len(values) != batch_size:
            raise ValueError(f"seed must be an int or {batch_size} per-environment ints, got {len(values)}")
        bad = [v for v in values if not 0 <= v <= hashing.MASK32]
        if bad:
            raise ValueError(f"per-environment seeds must lie in 0..2**32-1, got {bad[0]}")
    return torch.tensor([hashing.to_int32(v) for v in values], dtype=torch.int32)


class RewardSum:
    """Each agent's reward: the sum of ``weight * term`` over a config's reward terms.

    Terms that declare a :class:`~piloc.contract.api.FusedTerm` are computed by
    the simulator's step kernel (their packed :attr:`coefficients`); the
    others run in torch after the step, each output checked, and are added
    in config order.

    Args:
        terms: ``(label, plugin, weight, term)`` per configured term.
        batch_size: ``B`` of the reward's shape [B, U].
        n_agents: ``U`` of the reward's shape [B, U].
    """

    def __init__(self, terms: Sequence[tuple[str, str, float, RewardTerm]], batch_size: int, n_agents: int):
        self.terms = list(terms)
        self.shape = (batch_size, n_agents)
        fused = [(label, weight, term.fused) for label, _, weight, term in self.terms if term.fused is not None]
        self.coefficients = fused_reward.pack(fused)
        self.torch_terms = [(label, plugin, weight, term) for label, plugin, weight, term in self.terms
                            if term.fused is None]

    def reset(self, mask: torch.Tensor) -> None:
        """Tell every term that the masked environments (uint8 [B]) start an episode."""
        for label, plugin, _, term in self.terms:
            try:
                term.reset(mask)
            except Exception as error:  # noqa: BLE001 - re-raised naming the plugin
                raise PluginError(f"reward term {label!r} from plugin {plugin!r} raised in reset(): {error}") from error

    def contributions(self, sim: Simulator) -> dict[str, torch.Tensor]:
        """Each term's weighted value for the step ``sim`` just took: label -> float32 [B, U].

        For looking at a reward, not for the step loop: fused terms are
        evaluated one by one with the numpy reference's formula
        (:func:`piloc.sim.reference.fused_reward`), the one the kernel is
        tested against; their sum is what :meth:`__call__` returns.
        """
        from piloc.sim.reference import fused_reward as reference_formula

        quantities = sim.quantities()
        arrays = {key: value.cpu().numpy() for key, value in quantities.items()}
        out = {}
        for label, plugin, weight, term in self.terms:
            if term.fused is not None:
                packed = fused_reward.pack([(label, weight, term.fused)])
                out[label] = torch.from_numpy(reference_formula(arrays, packed)).to(sim.device)
            else:
                out[label] = weight * plugin_checks.reward(term(quantities), self.shape,
                                                           f"reward term {label!r} from plugin {plugin!r}")
        return out

    def __call__(self, sim: Simulator) -> torch.Tensor:
        """float32 [B, U]: the reward of the step ``sim`` just took (the kernel's part plus the torch terms)."""
        total = sim.reward.clone() if sim.computes_reward else None
        if self.torch_terms:
            quantities = sim.quantities()
            for label, plugin, weight, term in self.torch_terms:
                owner = f"reward term {label!r} from plugin {plugin!r}"
                try:
                    value = term(quantities)
                except Exception as error:  # noqa: BLE001 - re-raised naming the plugin
                    raise PluginError(f"{owner} raised in __call__(): {error}") from error
                value = weight * plugin_checks.reward(value, self.shape, owner)
                total = value if total is None else total + value
        if total is None:
            return torch.zeros(self.shape, dtype=torch.float32, device=sim.device)
        return total


class PilocEnv:
    """``B`` PILOC environments behind a batched torch API.

    The environment takes parts that are already built; the one way to
    build them from an experiment config is :func:`piloc.env.build.make_env`
    (also :meth:`from_config`), which the command line, the trainer, the
    evaluator, the PettingZoo wrapper and the benchmarks all use.

    Args:
        sim: the :class:`~piloc.sim.simulator.Simulator` holding the ``B`` worlds.
        comm: the :class:`~piloc.contract.api.CommStrategy` (bound to ``sim``).
        reward: the :class:`RewardSum` of the configured reward terms.
        planner: optional :class:`~piloc.contract.api.FallbackPlanner` that may
            replace the policy's actions before each step.
        observers: objects with ``on_episode_end(EpisodeBatch)``, told after
            every step in which an episode ended.
        autoreset: reset finished environments inside ``step`` (see module doc).
        plugin_names: ``role -> "name (plugin)"`` for error messages, e.g.
            ``{"comm strategy": "range (piloc-comm)"}``.
        goal_hint: optional :class:`~piloc.env.goal_hint.GoalHint`; the
            observation then has ``goal_hint`` float32 [B, U, 4], the Frontier
            planner's next move for each agent, kept current after every
            reset, restart and step.

    Abilities a part declares, never its identity, choose the fast paths:
    a comm strategy whose ``range_links`` is set has its links built inside
    the step kernel; one whose ``counts_links`` is true (its ``cost`` is the
    base class's) has its messages counted there; reward terms with a
    ``fused`` declaration are computed there (:mod:`piloc.sim.reward`).
    """

    def __init__(self, sim: Simulator, *, comm: CommStrategy, reward: RewardSum,
                 planner: FallbackPlanner | None = None, observers: Sequence = (), autoreset: bool = True,
                 plugin_names: dict[str, str] | None = None, goal_hint=None):
        if not isinstance(sim, Simulator):
            raise TypeError(f"PilocEnv takes a built Simulator, got {type(sim).__name__}; build environments "
                            "from a config with piloc.env.build.make_env(config, batch_size)")
        self.sim = sim
        self.config = sim.config
        self.batch_size, self.n_agents = sim.batch_size, self.config.n_agents
        self.device = sim.device
        self.autoreset = autoreset
        self.comm = comm
        self.reward = reward
        self.planner = planner
        self.observers = list(observers)
        self.plugin_names = dict(plugin_names or {})
        sim.set_reward(reward.coefficients)
        B = self.batch_size
        self._all = torch.ones(B, dtype=torch.uint8, device=self.device)
        self.active = self._all.clone()
        self.episode_return = torch.zeros(B, self.n_agents, dtype=torch.float32, device=self.device)
        self.episode_messages = torch.zeros(B, dtype=torch.float32, device=self.device)
        self.episode_bytes = torch.zeros(B, dtype=torch.float32, device=self.device)
        self.observation = {"grid": sim.grid, "pheromone": sim.window, "state": sim.state}
        if not self.config.pheromone_observation:
            # The ablation removes the mechanism from what agents see.
            del self.observation["pheromone"]
        self.goal_hint = goal_hint
        if goal_hint is not None:
            self.observation["goal_hint"] = goal_hint.hint
        self._needs_reset = True

    @classmethod
    def from_config(cls, config, batch_size: int, split: str = "train", **options) -> "PilocEnv":
        """:func:`piloc.env.build.make_env` (the one builder): an experiment config's environment."""
        from piloc.env.build import make_env

        return make_env(config, batch_size, split, **options)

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
        if self.goal_hint is not None:
            self.goal_hint.update(self._all)
        self.active.fill_(1)
        self.episode_return.zero_()
        self.episode_messages.zero_()
        self.episode_bytes.zero_()
        self._needs_reset = False
        return self.observation

    def restart(self, mask) -> dict[str, torch.Tensor]:
        """Cut the masked environments' episodes short and start their next ones.

        What auto-reset does to an episode that ended, for episodes that did
        not: each masked environment draws its next episode from its own
        seed stream, the others go on untouched. The cut episodes are not
        reported to episode observers and appear in no ``info["final"]``.

        Args:
            mask: bool [B], True for the environments to restart.
        Returns:
            the observation dict (live buffers).
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before restart()")
        mask = torch.as_tensor(mask)
        if mask.dtype != torch.bool or tuple(mask.shape) != (self.batch_size,):
            raise ValueError(f"restart mask must be bool ({self.batch_size},), got {mask.dtype} {tuple(mask.shape)}")
        mask = mask.to(self.device)
        if bool(mask.any()):
            self._next_episodes(mask, mask.nonzero().squeeze(1))
            if self.goal_hint is not None:
                self.goal_hint.restart(mask)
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
        shape = (self.batch_size, self.n_agents)
        if self.planner is not None:
            owner = self._owner("fallback planner", self.planner)
            chosen = self._call_plugin("fallback planner", "override", self.planner.override, actions)
            actions = plugin_checks.actions(chosen, shape, owner)
            info["fallback"] = plugin_checks.active(
                self._call_plugin("fallback planner", "active", self.planner.active), shape, owner)
        in_range = self.comm.range_links
        if in_range is not None:
            # The strategy's links are exactly the range graph: one fused kernel.
            links = sim.step_in_range(actions, mask, float(in_range))
        else:
            sim.move(actions, mask)
            links = self._links()
            sim.sense_and_observe(links, mask)
        if self.comm.counts_links:
            # The kernel counted the links it merged along.
            messages = sim.link_count.to(torch.float32)
            sent_bytes = messages * float(self.comm.message_bytes)
        else:
            messages, sent_bytes = plugin_checks.cost(
                self._call_plugin("comm strategy", "cost", self.comm.cost, links), self.batch_size,
                self._owner("comm strategy", self.comm))
        reward = self.reward(sim)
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
        ended = bool(done.any())
        restarting = ended and self.autoreset
        if self.goal_hint is not None:
            # Every hint, the ended episodes' final one included, is planned on the state
            # after this step's moves. The ended worlds' planner state is kept aside so
            # their next episode is planned from it, as the Frontier baseline would
            # (it never plans a final state).
            kept = self.goal_hint.planner.search.rows_state(done) if restarting else None
            self.goal_hint.update(None)
        if ended:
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
                self._next_episodes(done, ids)
                if self.goal_hint is not None:
                    # A new episode's first hint is planned on its first observation.
                    self.goal_hint.planner.search.load_rows_state(done, kept)
                    self.goal_hint.restart(done)
            else:
                self.active[ids] = 0
        return self.observation, reward, terminated, truncated, info

    # ------------------------------------------------------------ exact resume
    def state_dict(self) -> dict:
        """Everything that changes as the environments step: the simulator's state, the episode
        sums, which environments run, and the planner's state (when it has ``state_dict``)."""
        state = {
            "sim": self.sim.state_dict(),
            "env": {name: getattr(self, name).clone() for name in ("active", "episode_return", "episode_messages",
                                                                  "episode_bytes")},
            "needs_reset": self._needs_reset,
            "max_steps": self.config.max_steps,
        }
        if self.planner is not None and hasattr(self.planner, "state_dict"):
            state["planner"] = self.planner.state_dict()
        if self.goal_hint is not None:
            state["goal_hint"] = self.goal_hint.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` in place. Raises ValueError naming what does not fit."""
        for key in ("sim", "env", "max_steps"):
            if key not in state:
                raise ValueError(f"environment state has no {key!r}: it was saved by an older piloc, so a run "
                                 "cannot resume exactly; start a new run (its weights still load)")
        self.sim.load_state_dict(state["sim"])
        for name, value in state["env"].items():
            target = getattr(self, name)
            if tuple(target.shape) != tuple(value.shape):
                raise ValueError(f"environment tensor {name!r} {tuple(value.shape)} does not fit this env "
                                 f"({tuple(target.shape)}); was the world config changed?")
            target.copy_(value)
        if self.planner is not None and hasattr(self.planner, "load_state_dict"):
            if "planner" not in state:
                raise ValueError("environment state has no planner state, but this env has a planner")
            self.planner.load_state_dict(state["planner"])
        if self.goal_hint is not None:
            if "goal_hint" not in state:
                raise ValueError("environment state has no goal-hint planner state, but this env plans goal hints")
            self.goal_hint.load_state_dict(state["goal_hint"])
        self._needs_reset = bool(state.get("needs_reset", False))
        self.config.max_steps = int(state["max_steps"])

    # -------------------------------------------------------------- helpers
    def _owner(self, role: str, part) -> str:
        """How errors name a part: its role and ``name (plugin)`` when known."""
        return f"{role} {self.plugin_names.get(role, type(part).__name__)!r}"

    def _call_plugin(self, role: str, method: str, function, *args):
        try:
            return function(*args)
        except Exception as error:  # noqa: BLE001 - re-raised naming the plugin
            owner = self.plugin_names.get(role, type(getattr(function, "__self__", function)).__name__)
            raise PluginError(f"{role} {owner!r} raised in {method}(): {error}") from error

    def _links(self) -> torch.Tensor:
        links = self._call_plugin("comm strategy", "links", self.comm.links, self.sim.positions, self.sim.step_count)
        return plugin_checks.links(links, (self.batch_size, self.n_agents, self.n_agents),
                                   self._owner("comm strategy", self.comm))

    def _reset_masked(self, mask: torch.Tensor, override) -> None:
        self.sim.reset(mask, override)
        in_range = self.comm.range_links
        if in_range is not None:
            self.sim.sense_in_range(mask, float(in_range))  # the kernel builds the range links
        else:
            self.sim.sense_and_observe(self._links(), mask, stepping=False)
        self.reward.reset(mask)
        if self.planner is not None:
            self._call_plugin("fallback planner", "reset", self.planner.reset, mask)

    def _next_episodes(self, mask: torch.Tensor, ids: torch.Tensor) -> None:
        """Start the next episode of each environment in bool ``mask`` [B] (``ids`` its indices)."""
        chosen = mask.to(torch.uint8)
        self.sim.next_episode(chosen)
        self._reset_masked(chosen, None)
        self.active[ids] = 1
        self.episode_return[ids] = 0
        self.episode_messages[ids] = 0
        self.episode_bytes[ids] = 0

    def _tell_observers(self, final: dict) -> None:
        if not self.observers:
            return
        from piloc.contract.api import EpisodeBatch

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
            try:
                actions = torch.as_tensor(np.asarray(actions))
            except (TypeError, ValueError, RuntimeError):
                # Strings, None, ragged lists: numpy or torch cannot make integers of them.
                raise ValueError(f"actions must be an integer tensor of shape {expected} with values 0..3, got "
                                 f"{type(actions).__name__} {str(actions)[:60]!r}") from None
        if actions.dtype.is_floating_point or actions.dtype.is_complex or actions.dtype == torch.bool:
            raise ValueError(f"actions must be an integer tensor of shape {expected}, got dtype {actions.dtype}")
        if tuple(actions.shape) != expected:
            raise ValueError(f"actions must have shape {expected} (envs, agents), got {tuple(actions.shape)}")
        if actions.dtype in (torch.uint16, torch.uint32, torch.uint64):
            # torch has few kernels for these (no aminmax); any value above 3 stays above 3 in int64,
            # except uint64 ones past 2^63, which wrap negative and are refused as well.
            actions = actions.to(torch.int64)
        lowest, highest = torch.aminmax(actions)  # one pass, not three
        if int(lowest) < 0 or int(highest) > 3:
            bad = actions[(actions < 0) | (actions > 3)][0].item()
            raise ValueError(f"actions must be in 0..3 (left, up, right, down), got {bad}")
        return actions.to(device=self.device, dtype=torch.int32).contiguous()
