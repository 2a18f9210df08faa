"""The batched env as a native TorchRL ``EnvBase``: ``B`` worlds in one Taichi call, as TensorDicts.

:class:`PilocTorchRLEnv` wraps :class:`piloc.env.PilocEnv` (auto-reset on)
for TorchRL's collectors, transforms and loss modules. With ``B``
environments, ``U`` agents, map side ``N`` and window side ``l``, every step
reads and writes (TorchRL's multi-agent layout, one group ``"agents"``):

* ``("agents", "observation", "grid")`` uint8 [B, U, 3, N, N] and
  ``("agents", "observation", "pheromone")`` float32 [B, U, l, l] (absent
  in the ``-ph`` ablation): each agent's maps and pheromone window, codes
  as in :mod:`piloc.env`;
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
when TorchRL then calls ``reset`` with a ``"_reset"`` mask, so no world
steps twice and none is reset twice.

Copies: the simulator's buffers are torch tensors already (no numpy
conversion); each step copies them once into the step's TensorDict,
because the next step rewrites them in place and TorchRL keeps what a step
returns (a rollout stacks them).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from piloc.env.action_mask import action_mask, agent_cells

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
            ``fallback``, ``threads``), except ``autoreset``, which is on.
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
        self._make_specs()

    # ---------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        env, cfg = self.piloc_env, self.piloc_env.config
        B, U, N = env.batch_size, env.n_agents, cfg.map_size
        self.observation_keys_present = [key for key in ("grid", "pheromone") if key in env.observation]
        per_agent = {"grid": Bounded(0, 255, (B, U, 3, N, N), dtype=torch.uint8)}
        if "pheromone" in self.observation_keys_present:
            side = cfg.window
            per_agent["pheromone"] = Bounded(0.0, float(cfg.pheromone_max), (B, U, side, side), dtype=torch.float32)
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
        partial = tensordict is not None and "_reset" in tensordict.keys()
        if not (partial and self._started):
            # A full reset: every world starts the episode its seed gives (piloc.env seeding).
            self.piloc_env.reset(seed=self._seed)
            self._started = True
        # After a partial reset request the finished worlds already started their next
        # episode inside the last step (auto-reset): their live buffers hold its first observation.
        observation = self._observation_now()
        done = torch.zeros((self.piloc_env.batch_size, 1), dtype=torch.bool)
        out = TensorDict({**observation, "done": done, "terminated": done.clone(), "truncated": done.clone()},
                         batch_size=self.batch_size)
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action"))
        _, reward, terminated, truncated, info = self.piloc_env.step(actions)
        observation = self._observation_now()
        final = info.get("final")
        if final is not None:
            # The worlds that ended were reset in this step: "next" must show their last observation.
            self._put_final(observation, final)
        observation[GROUP]["reward"] = reward.unsqueeze(-1).clone()
        done = (terminated | truncated).unsqueeze(-1)
        return TensorDict({**observation, "done": done, "terminated": terminated.unsqueeze(-1).clone(),
                           "truncated": truncated.unsqueeze(-1).clone()}, batch_size=self.batch_size)

    # ---------------------------------------------------------------- helpers
    def _observation_now(self) -> dict:
        """Copies of the live buffers in the specs' layout, the action mask computed from them."""
        env = self.piloc_env
        grid = env.observation["grid"].clone()
        # The simulator knows where the agents are; reading it off the trail would cost an argmax per step.
        cells = env.sim.positions.to(torch.int64)
        mask = action_mask(grid[:, :, 0], cells[..., 0], cells[..., 1])
        self.action_spec[GROUP, "action"].update_mask(mask)
        per_agent = {"grid": grid}
        if "pheromone" in self.observation_keys_present:
            per_agent["pheromone"] = env.observation["pheromone"].clone()
        B, U = env.batch_size, env.n_agents
        return {
            GROUP: TensorDict({"observation": TensorDict(per_agent, batch_size=(B, U)), "action_mask": mask},
                              batch_size=(B, U)),
            "state": env.observation["state"].clone(),
            "targets_found": env.sim.targets_found.to(torch.int64).unsqueeze(-1),
        }

    def _put_final(self, observation: dict, final: dict) -> None:
        """Write the finished worlds' last observation (``info["final"]``) over their first new one."""
        ids = final["env_ids"]
        agents = observation[GROUP]
        last = final["observation"]
        agents["observation", "grid"][ids] = last["grid"]
        if "pheromone" in self.observation_keys_present:
            agents["observation", "pheromone"][ids] = last["pheromone"]
        observation["state"][ids] = last["state"]
        rows, cols = agent_cells(last["grid"][:, :, 2])
        agents["action_mask"][ids] = action_mask(last["grid"][:, :, 0], rows, cols)
        observation["targets_found"][ids] = final["targets_found"].to(torch.int64).unsqueeze(-1)
