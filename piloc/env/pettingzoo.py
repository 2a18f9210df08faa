"""One PILOC world behind PettingZoo's ``ParallelEnv`` API.

:class:`PilocParallelEnv` wraps a :class:`piloc.env.PilocEnv` with
``batch_size=1`` and ``autoreset=False``. Use it to plug PILOC into
PettingZoo tooling; train with the batched env, which is many times faster.

With ``U`` agents, map side ``N``, window side ``l`` and ``P_max`` the
pheromone ceiling:

* agents: ``"agent_0"`` .. ``"agent_{U-1}"``; all of them act every step
  and all leave ``self.agents`` together when the episode ends.
* observation per agent, a ``dict`` of numpy copies (safe to keep):
    - ``grid`` uint8 [3, N, N]: obstacle map, exploration map, position
      trail (codes in ``piloc.env``).
    - ``pheromone`` float32 [l, l]: the pheromone window, in ``[0, P_max]``
      (the field is clipped at ``P_max`` before it evaporates); absent when
      ``world.pheromone_observation`` is False.
    - ``goal_hint`` float32 [4]: the Frontier planner's next move as a
      one-hot (zeros without a goal, :mod:`piloc.env.goal_hint`); only when
      the env plans it (an experiment whose model reads it, such as
      ``model=egocentric-lean-goal``, or ``goal_hint=True``).
    - ``action_mask`` int8 [4]: 1 for the moves (left, up, right, down)
      the agent's own obstacle map allows (:mod:`piloc.env.action_mask`),
      under the name PettingZoo and TorchRL clients look for. It is advice:
      a refused move is still legal and counts as a collision.
* action per agent: an integer in 0..3 (left, up, right, down).
* reward per agent: a Python float; terminations and truncations: bools,
  the same for every agent (all targets found / step limit reached).
* ``state()``: uint8 [4, N, N], the global state for a centralised critic.
* infos per agent hold the same keys from ``reset`` on, so that clients
  that build an info spec at reset (TorchRL's ``PettingZooWrapper``) can
  fill it at every step: ``targets_found`` (int), ``episode_return``
  (float, the agent's return so far), ``episode_length`` (int, steps so
  far) and, with a fallback planner, ``fallback`` (bool, it drove the
  agent this step).

Seeding: ``reset(seed=s)`` starts a seed sequence ``s``; its episode ``k``
(``k = 0`` for that reset, then one more per ``reset(seed=None)``) is played
with the per-environment seed ``hashing.env_seed(s, k)``, the seed that
environment ``k`` of ``PilocEnv.reset(seed=s)`` gets. So identical seeds give
identical trajectories, and a fresh env behaves as if reset with ``seed=0``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from piloc.env import AGENT_OBSERVATION_KEYS, PilocEnv
from piloc.env.action_mask import action_mask
from piloc.sim import hashing
from piloc.sim.config import WorldConfig

ACTION_NAMES = ("left", "up", "right", "down")
RENDER_MODES = ("rgb_array",)


def episode_seed(root: int, episode: int) -> int:
    """uint32 per-environment seed of episode ``episode`` of seed sequence ``root``."""
    return hashing.env_seed(root, episode)


class PilocParallelEnv(ParallelEnv):
    """One PILOC environment as a PettingZoo parallel env.

    Args:
        config: world settings (``WorldConfig``; default: the experiment's),
            or an experiment config (a name such as ``"piloc-ph"``, a YAML
            path, or a loaded ``DictConfig``).
        maps: bool-like [M, N, N] pool of free cells, or a ``MapSet``;
            default: the experiment's training split.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns
            uint8 [H, W, 3], see ``piloc.pictures.render.frame``).
        render_scale: pixels per cell of rendered frames.
        experiment: the experiment config whose plugins (comm strategy, reward
            terms, fallback planner) the environment uses, when ``config`` is
            world settings; default ``"piloc"``.
        build_options: passed to :func:`piloc.env.build.make_env` (``split``,
            ``fallback``, ``backend``, ``threads``, ``goal_hint``), except ``batch_size``
            and ``autoreset``, which this wrapper fixes at 1 and False.
    """

    metadata = {"name": "piloc_v0", "render_modes": list(RENDER_MODES)}

    def __init__(self, config=None, maps=None, render_mode: str | None = None, *, render_scale: int = 8,
                 experiment="piloc", **build_options):
        from piloc.config import load_config
        from piloc.env.build import make_env

        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed: None or 'rgb_array'")
        self.render_mode = render_mode
        self.render_scale = render_scale
        fixed = sorted({"batch_size", "autoreset"} & build_options.keys())
        if fixed:
            raise ValueError(f"{', '.join(fixed)} cannot be set: PilocParallelEnv is one environment "
                             "without auto-reset; use piloc.env.build.make_env for batches")
        world = config if isinstance(config, WorldConfig) else None
        if world is None and config is not None:
            experiment = config
        experiment = load_config(experiment) if isinstance(experiment, str) else experiment
        self.piloc_env: PilocEnv = make_env(experiment, 1, autoreset=False, maps=maps, world=world,
                                            **build_options)
        self.config = config = self.piloc_env.config
        n, side = config.map_size, config.window
        self.possible_agents = [f"agent_{i}" for i in range(config.n_agents)]
        self.agents: list[str] = []
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        # The "-ph" ablation (world.pheromone_observation=False) drops the window;
        # the goal hint is there only when the env plans it.
        self._observation_keys = [key for key in AGENT_OBSERVATION_KEYS if key in self.piloc_env.observation]
        self._observation_keys.append("action_mask")
        boxes = {
            "grid": lambda: spaces.Box(0, 255, (3, n, n), np.uint8),
            "pheromone": lambda: spaces.Box(0.0, float(config.pheromone_max), (side, side), np.float32),
            "goal_hint": lambda: spaces.Box(0.0, 1.0, (len(ACTION_NAMES),), np.float32),
            "action_mask": lambda: spaces.MultiBinary(len(ACTION_NAMES)),
        }
        # One space object per agent, built once: PettingZoo requires the same
        # object on every call, so that seeding a space sticks.
        self.observation_spaces = {
            agent: spaces.Dict({key: boxes[key]() for key in self._observation_keys})
            for agent in self.possible_agents
        }
        self.action_spaces = {agent: spaces.Discrete(len(ACTION_NAMES)) for agent in self.possible_agents}
        self.state_space = spaces.Box(0, 255, (4, n, n), np.uint8)
        self._seed_root = 0
        self._episode = -1  # the next reset(seed=None) plays episode 0 of seed sequence 0
        self._started = False
        self._last_fallback = None  # bool [U]: the agents the planner drove in the last step, for render()

    # ------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[self._check_agent(agent)]

    # ---------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        Args:
            seed: a non-negative int starts seed sequence ``seed``; ``None``
                plays the next episode of the current sequence.
            options: ``{"map_id": k}`` plays map ``k`` of the pool this
                episode (default: drawn from the seed). Other keys are ignored.
        Returns:
            ``(observations, infos)``, dicts keyed by agent.
        """
        if seed is None:
            root, episode = self._seed_root, self._episode + 1
        elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**64:
            raise ValueError(f"seed={seed!r} is not allowed; give an int in 0..2**64-1 or None")
        else:
            root, episode = int(seed), 0
        map_ids = None
        map_id = (options or {}).get("map_id")
        if map_id is not None:
            pool = self.piloc_env.sim.n_maps
            if isinstance(map_id, bool) or not isinstance(map_id, (int, np.integer)) or not 0 <= map_id < pool:
                raise ValueError(f"options['map_id']={map_id!r} is not allowed; give an int in 0..{pool - 1}")
            map_ids = [int(map_id)]
        self._seed_root, self._episode = root, episode
        self.piloc_env.reset(seed=[episode_seed(root, episode)], map_ids=map_ids)
        self._started = True
        self._last_fallback = None
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos(self.agents, fallback=None, final=None)

    def step(self, actions: dict[str, Any]):
        """Move every live agent one step.

        Args:
            actions: one action (int in 0..3) per agent in ``self.agents``.
        Returns:
            ``(observations, rewards, terminations, truncations, infos)``,
            dicts keyed by the agents that acted (infos: see the module doc).
            When the episode ends, ``self.agents`` becomes empty and the
            infos' ``episode_return`` and ``episode_length`` are the episode's.
        Raises:
            RuntimeError: before ``reset()`` or after the episode ended.
            ValueError: naming the agent whose action is missing, unknown
                or not an integer in 0..3.
        """
        if not self.agents:
            state = "the episode has ended" if self._started else "the env has not been reset"
            raise RuntimeError(f"step() called but {state}; call reset() first")
        batch_actions = self._check_actions(actions)
        _, reward, terminated, truncated, info = self.piloc_env.step(batch_actions)
        self._last_fallback = info["fallback"][0].cpu().numpy() if "fallback" in info else None
        acting = self.agents
        done_terminated, done_truncated = bool(terminated[0]), bool(truncated[0])
        rewards = {agent: float(reward[0, i]) for i, agent in enumerate(acting)}
        terminations = dict.fromkeys(acting, done_terminated)
        truncations = dict.fromkeys(acting, done_truncated)
        infos = self._infos(acting, info.get("fallback"), info.get("final"))
        observations = self._observations()
        if done_terminated or done_truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """uint8 [4, N, N] copy of the global state (see ``piloc.env``)."""
        self._check_started("state()")
        return self.piloc_env.observation["state"][0].cpu().numpy().copy()

    def render(self) -> np.ndarray | None:
        """uint8 [H, W, 3] frame of the world in ``"rgb_array"`` mode; ``None`` without a render mode.

        The frame of ``piloc.pictures.annotate.annotated_frame``: the world and
        each agent's map, with a title strip (step, targets found, comm
        strategy), the map exchanges, found targets and fallback-driven
        agents drawn on the world, and a legend.
        """
        if self.render_mode is None:
            gymnasium.logger.warn("render() was called without a render_mode; pass render_mode='rgb_array'")
            return None
        self._check_started("render()")
        from piloc.pictures.annotate import annotated_frame

        return annotated_frame(self.piloc_env, 0, scale=self.render_scale, fallback=self._last_fallback)

    def close(self) -> None:
        pass

    # ------------------------------------------------------------ helpers
    def _check_agent(self, agent: str) -> str:
        if agent not in self._agent_index:
            raise ValueError(f"unknown agent {agent!r}; this env has {', '.join(self.possible_agents)}")
        return agent

    def _check_started(self, what: str) -> None:
        if not self._started:
            raise RuntimeError(f"{what} called before reset(); call reset() first")

    def _check_actions(self, actions: dict[str, Any]) -> torch.Tensor:
        """int64 [1, U] from a dict of one action per live agent."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict of agent name -> action, got {type(actions).__name__}")
        live = ", ".join(self.agents)
        for agent in actions:
            if agent not in self.agents:
                raise ValueError(f"actions names unknown agent {agent!r}; the live agents are {live}")
        values = []
        for agent in self.agents:
            if agent not in actions:
                raise ValueError(f"actions has no action for {agent}; give one per live agent ({live})")
            values.append(self._check_action(agent, actions[agent]))
        return torch.tensor([values], dtype=torch.int64)

    @staticmethod
    def _check_action(agent: str, action) -> int:
        allowed = ", ".join(f"{i} {name}" for i, name in enumerate(ACTION_NAMES))
        value = np.asarray(action)
        if value.size != 1 or value.dtype.kind not in "iu":
            raise ValueError(f"action for {agent} must be one integer in 0..3 ({allowed}), got {action!r}")
        value = int(value.reshape(()))
        if not 0 <= value < len(ACTION_NAMES):
            raise ValueError(f"action for {agent} is {value}, out of range; allowed is 0..3 ({allowed})")
        return value

    def _infos(self, agents: list[str], fallback, final) -> dict[str, dict[str, Any]]:
        """One info dict per agent, with the same keys at every step (module doc)."""
        env = self.piloc_env
        found = int(env.sim.targets_found[0])
        if final is not None:  # the env has reset its running sums; the episode's are in ``final``
            returns, length = final["episode_return"][0], int(final["episode_length"][0])
        else:
            returns, length = env.episode_return[0], int(env.sim.step_count[0])
        infos = {agent: {"targets_found": found, "episode_return": float(returns[i]), "episode_length": length}
                 for i, agent in enumerate(agents)}
        if env.planner is not None:
            for i, agent in enumerate(agents):
                infos[agent]["fallback"] = bool(fallback[0, i]) if fallback is not None else False
        return infos

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        arrays = {key: self.piloc_env.observation[key][0].cpu().numpy()
                  for key in self._observation_keys if key != "action_mask"}
        grid = self.piloc_env.observation["grid"][0]
        cells = self.piloc_env.sim.positions[0].to(torch.int64)  # where the trail's argmax would say
        arrays["action_mask"] = action_mask(grid[:, 0], cells[:, 0], cells[:, 1]).to(torch.int8).numpy()
        # Copies: the env rewrites these buffers in place on the next step.
        return {agent: {key: array[i].copy() for key, array in arrays.items()}
                for i, agent in enumerate(self.agents)}
