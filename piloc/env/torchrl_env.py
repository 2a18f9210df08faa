"""The batched env as a native TorchRL ``EnvBase``: ``B`` worlds in one Taichi call, as TensorDicts.

:class:`PilocTorchRLEnv` wraps :class:`piloc.env.PilocEnv` (auto-reset on)
for TorchRL's collectors, transforms and loss modules. With ``B``
environments, ``U`` agents, map side ``N`` and window side ``l``, every step
reads and writes (TorchRL's multi-agent layout, one group ``"agents"``):

* ``("agents", "observation", "grid")`` uint8 [B, U, 3, N, N] and
  ``("agents", "observation", "pheromone")`` float32 [B, U, l, l] (absent
  in the ``-ph`` ablation): each agent's maps and pheromone window, codes
  as in :mod:`piloc.env`;
* ``("agents", "observation", "goal_hint")`` float32 [B, U, 4], only when the
  env plans it (a model that reads it, such as ``model=egocentric-lean-goal``,
  or ``goal_hint=True``): the Frontier planner's next move, one-hot
  (:mod:`piloc.env.goal_hint`);
* ``("agents", "action_mask")`` bool [B, U, 4]: the moves the agent's own
  obstacle map allows (:mod:`piloc.env.action_mask`); the action spec is
  masked with it, so ``rand_action`` keeps to it;
* ``("agents", "action")`` int64 [B, U] in 0..3 (left, up, right, down);
* ``("agents", "reward")`` float32 [B, U, 1];
* ``"state"`` uint8 [B, 4, N, N]: the global state for a centralised critic;
* ``"done"``, ``"terminated"``, ``"truncated"`` bool [B, 1] (the whole team's
  episode ends together) and ``"targets_found"`` int64 [B, 1].

Auto-reset, the TorchRL way: piloc resets a finished world inside the same
step; this env returns that world's *last* observation under ``"next"``
(from ``info["final"]``) and its *first* observation of the new episode
in the next step's root (``maybe_reset``, or ``reset`` with a ``"_reset"``
mask), so no world steps twice and none is reset twice. A ``"_reset"``
mask that names a world still in its episode cuts that episode short
(:meth:`piloc.env.PilocEnv.restart`).

Copies: the simulator's buffers are torch tensors already (no numpy
conversion); each step copies them once into the step's TensorDict,
because the next step rewrites them in place and TorchRL keeps what a step
returns (a rollout stacks them). A step in which some worlds ended costs
one more copy: ``step_and_maybe_reset`` hands back two TensorDicts, the
step's (``"next"`` holds the last observation) and the next step's root
(the first observation of the new episode), which must not share memory.
:meth:`PilocTorchRLEnv.maybe_reset` makes that root from the rows it kept
in the step; TorchRL's generic partial reset would merge every leaf with
``torch.where``, about ten times slower at ``B=1024``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from piloc.env.action_mask import action_mask, agent_cells
from piloc.env.batched import AGENT_OBSERVATION_KEYS

GROUP = "agents"


class PilocTorchRLEnv(EnvBase):
    """``B`` PILOC worlds as one TorchRL environment with ``batch_size=[B]``.

    Args:
        batch_size: ``B``, the number of worlds stepped together.
        experiment: an experiment name, YAML path or loaded config (its
            world, maps and plugins; default ``"piloc"``).
        world: world settings to use instead of the experiment's.
        maps: a ``MapSet`` or bool [M, N, N] map pool instead of the experiment's.
        seed: the seed of the first :meth:`reset` (``set_seed`` changes it).
        build_options: passed to :func:`piloc.env.build.make_env` (``split``,
            ``fallback``, ``threads``, ``goal_hint``), except ``autoreset``, which is on.
    """

    batch_locked = True

    def __init__(self, batch_size: int = 64, experiment="piloc", *, world=None, maps=None, seed: int = 0,
                 **build_options):
        from piloc.config import load_config
        from piloc.env.build import make_env

        if "autoreset" in build_options:
            raise ValueError("autoreset cannot be set: PilocTorchRLEnv resets finished worlds the TorchRL way "
                             "(module doc)")
        config = load_config(experiment) if isinstance(experiment, str) else experiment
        self.piloc_env = make_env(config, batch_size, autoreset=True, world=world, maps=maps, **build_options)
        super().__init__(batch_size=torch.Size([self.piloc_env.batch_size]), device=self.piloc_env.device)
        self._seed = int(seed)
        self._started = False
        # bool [B]: the worlds whose episode started since the last step (a partial reset skips them).
        self._fresh = torch.ones(self.piloc_env.batch_size, dtype=torch.bool)
        # The first observation of the worlds the last step restarted (rows of _fresh), for maybe_reset.
        self._first_rows = None
        self._make_specs()

    # ---------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        env, cfg = self.piloc_env, self.piloc_env.config
        B, U, N = env.batch_size, env.n_agents, cfg.map_size
        self.observation_keys_present = [key for key in AGENT_OBSERVATION_KEYS if key in env.observation]
        per_agent = {"grid": Bounded(0, 255, (B, U, 3, N, N), dtype=torch.uint8)}
        if "pheromone" in self.observation_keys_present:
            side = cfg.window
            per_agent["pheromone"] = Bounded(0.0, float(cfg.pheromone_max), (B, U, side, side), dtype=torch.float32)
        if "goal_hint" in self.observation_keys_present:
            per_agent["goal_hint"] = Bounded(0.0, 1.0, (B, U, 4), dtype=torch.float32)
        self.observation_spec = Composite({
            GROUP: Composite({
                "observation": Composite(per_agent, shape=(B, U)),
                "action_mask": Categorical(2, (B, U, 4), dtype=torch.bool),
            }, shape=(B, U)),
            "state": Bounded(0, 255, (B, 4, N, N), dtype=torch.uint8),
            "targets_found": Bounded(0, cfg.n_targets, (B, 1), dtype=torch.int64),
        }, shape=(B,))
        self.action_spec = Composite({GROUP: Composite({"action": Categorical(4, (B, U), dtype=torch.int64)},
                                                       shape=(B, U))}, shape=(B,))
        self.reward_spec = Composite({GROUP: Composite({"reward": Unbounded((B, U, 1), dtype=torch.float32)},
                                                       shape=(B, U))}, shape=(B,))
        self.done_spec = Composite({key: Categorical(2, (B, 1), dtype=torch.bool)
                                    for key in ("done", "terminated", "truncated")}, shape=(B,))

    # ---------------------------------------------------------------- TorchRL hooks
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._seed = int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        requested = None if tensordict is None else tensordict.get("_reset", None)
        if requested is None or not self._started:
            # A full reset: every world starts the episode its seed gives (piloc.env seeding).
            self.piloc_env.reset(seed=self._seed)
            self._started = True
            self._fresh.fill_(True)
        else:
            # A partial one: the worlds that ended in the last step started their next episode
            # inside it (auto-reset); the others asked for are cut short here, the same way.
            cut = requested.reshape(self.piloc_env.batch_size) & ~self._fresh
            if bool(cut.any()):
                self.piloc_env.restart(cut)
                self._fresh |= cut
        self._first_rows = None
        observation = self._observation_now()
        done = torch.zeros((self.piloc_env.batch_size, 1), dtype=torch.bool)
        for key in ("done", "terminated", "truncated"):
            observation.set(key, done.clone())
        return observation

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action"))
        _, reward, terminated, truncated, info = self.piloc_env.step(actions)
        observation = self._observation_now()
        final = info.get("final")
        self._fresh = terminated | truncated
        self._first_rows = None
        if final is not None:
            # The worlds that ended were reset inside this step: keep the first observation of
            # their new episode for maybe_reset, and show their last one under "next".
            ids = final["env_ids"]
            self._first_rows = observation[ids]
            observation[ids] = self._final_observation(final)
        observation.set((GROUP, "reward"), reward.unsqueeze(-1).clone())  # the env's buffer, rewritten next step
        observation.set("terminated", terminated.unsqueeze(-1))
        observation.set("truncated", truncated.unsqueeze(-1))
        observation.set("done", self._fresh.unsqueeze(-1).clone())  # TorchRL may write into what it is given
        return observation

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The next step's root after :meth:`step`: the finished worlds' first observation.

        piloc reset the finished worlds inside the step, so nothing is
        stepped or reset here: the root is ``tensordict`` (the step's
        ``"next"``, through ``step_mdp``) with the rows of those worlds
        replaced by the first observation the step kept, in new tensors,
        so the step's own output keeps the last observation. Any other
        input (a done mask that is not the last step's) goes through
        TorchRL's generic partial reset, which gives the same result.
        """
        first, self._first_rows = self._first_rows, None
        done = tensordict.get("done", None)
        if first is None or done is None or not torch.equal(done.reshape(-1), self._fresh):
            return super().maybe_reset(tensordict)
        ids = self._fresh.nonzero().squeeze(1)
        kept = set(first.keys(include_nested=True, leaves_only=True))
        root = tensordict.copy()  # new containers over the same leaves; each leaf changed below is a new tensor
        for key in list(root.keys(include_nested=True, leaves_only=True)):
            if key in ("done", "terminated", "truncated"):
                # Only the worlds that ended were done, and they have just started again.
                root.set(key, torch.zeros_like(done))
                continue
            leaf = root.get(key).clone()
            # What the root carries besides the observation (the last action) is zero for the
            # new episodes, as TorchRL's generic reset pads it.
            leaf[ids] = first.get(key) if key in kept else 0
            root.set(key, leaf)
        return root

    # ---------------------------------------------------------------- helpers
    def _observation_now(self) -> TensorDict:
        """Copies of the live buffers in the specs' layout, the action mask computed from them."""
        env = self.piloc_env
        grid = env.observation["grid"].clone()
        # The simulator knows where the agents are; reading it off the trail would cost an argmax per step.
        cells = env.sim.positions.to(torch.int64)
        mask = action_mask(grid[:, :, 0], cells[..., 0], cells[..., 1])
        # The spec keeps its own copy: a step writes the finished worlds' last masks over these rows,
        # while the spec must hold what the next action is drawn from (the new episodes' first).
        self.action_spec[GROUP, "action"].update_mask(mask.clone())
        per_agent = {key: grid if key == "grid" else env.observation[key].clone()
                     for key in self.observation_keys_present}
        return self._as_tensordict(per_agent, mask, env.observation["state"].clone(),
                                   env.sim.targets_found.to(torch.int64).unsqueeze(-1))

    def _final_observation(self, final: dict) -> TensorDict:
        """The finished worlds' last observation (``info["final"]``), D rows in the specs' layout."""
        last = final["observation"]
        per_agent = {key: last[key] for key in self.observation_keys_present}
        rows, cols = agent_cells(last["grid"][:, :, 2])
        mask = action_mask(last["grid"][:, :, 0], rows, cols)
        return self._as_tensordict(per_agent, mask, last["state"],
                                   final["targets_found"].to(torch.int64).unsqueeze(-1))

    def _as_tensordict(self, per_agent: dict, mask: torch.Tensor, state: torch.Tensor,
                       targets_found: torch.Tensor) -> TensorDict:
        """The observation entries of a step for ``D`` worlds (``D = B`` or the finished ones)."""
        D, U = state.shape[0], self.piloc_env.n_agents
        agents = TensorDict({"observation": TensorDict(per_agent, batch_size=(D, U)), "action_mask": mask},
                            batch_size=(D, U))
        return TensorDict({GROUP: agents, "state": state, "targets_found": targets_found}, batch_size=(D,))
