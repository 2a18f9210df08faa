"""MASAC: discrete soft actor-critic for the team, with per-agent twin critics on the global state.

* **Actor**: the chosen model's actor (``model=egocentric``), shared by all
  agents, sampling from its masked categorical distribution; refused moves
  have probability 0, so they are never taken and never enter a target.
* **Critics**: two Q networks (and their Polyak targets), each the
  egocentric critic torso with four outputs: Q_i(s, a_i) for every move of
  agent i, read from the global state cut around agent i (the union of all
  maps, every agent's cell, the pheromone field, agent i's own trail) plus
  the fraction of targets left and the step count. They are per-agent
  critics of the global state rather than one critic of the joint action:
  SPEC's rewards are per agent, so each agent's critic learns its own return,
  and a joint-action input grows as 4^U while the other agents' moves are
  already summarised by the state they act in. This is the centralised
  critic of MAPPO with action values instead of a state value.
* **Targets** (discrete SAC, Christodoulou 2019): the expectation over the
  next policy of min(Q1', Q2') - alpha log pi, computed exactly over the four
  moves; n-step returns from the replay buffer.
* **Temperature**: log(alpha) is tuned so the policy's entropy tracks
  ``train.masac.target_entropy_ratio`` times the largest entropy of each
  state's allowed moves (log of their number): a fixed target such as
  0.98 log 4 cannot be reached where walls leave two moves.

The paper does not describe its MASAC; this one follows the discrete-SAC
recipe with the settings of ``train.masac`` and ``train.offpolicy``.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn

from piloc.train.config import ConfigError, TrainConfig
from piloc.train.egocentric import EgoNet, _flat, critic_scalars
from piloc.train.optim import adam, clip_grad_norm
from piloc.train.qmix import allowed_moves, update_targets
from piloc.train.replay import Batch

N_ACTIONS = 4


class TwinCritic(nn.Module):
    """Two per-agent Q networks of the global state: ``q1``, ``q2`` float32 [E, U, 4] (module doc)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        ego = model.cfg.egocentric
        scalars = 2 if model.uses_scalars else 0
        self.q1 = EgoNet(6, 5, scalars, N_ACTIONS, 1.0, ego)
        self.q2 = EgoNet(6, 5, scalars, N_ACTIONS, 1.0, ego)

    def forward(self, inputs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        local = inputs["state_local"]
        e, u = local.shape[:2]
        scalars = inputs.get("scalars")
        if scalars is not None:
            scalars = scalars[:, None, :].expand(e, u, scalars.shape[-1]).reshape(e * u, -1)
        views = (_flat(local), _flat(inputs["state_coarse"]))
        return (self.q1(*views, scalars).reshape(e, u, N_ACTIONS),
                self.q2(*views, scalars).reshape(e, u, N_ACTIONS))


class MasacLearner:
    """The MASAC actor, twin critics, their targets, the temperature and the optimisers (module doc).

    Args:
        model: a freshly built egocentric model with a state critic; its
            actor acts, its own (state-value) critic is not used.
        cfg: the run's train settings; n_agents, n_targets, max_steps describe the world.
    """

    kind = "masac"
    deterministic = False  # validation samples from the policy, as MAPPO's does

    def __init__(self, model: nn.Module, cfg: TrainConfig, n_agents: int, n_targets: int, max_steps: int,
                 grid_side: int):
        if cfg.network.model != "egocentric" or cfg.network.critic_input != "state":
            raise ConfigError("algo=masac needs model=egocentric with train.network.critic_input=state (its "
                              f"critics are the egocentric state critic with action outputs); got "
                              f"model={cfg.network.model}, critic_input={cfg.network.critic_input}")
        self.model, self.cfg = model, cfg
        self.n_targets, self.max_steps = n_targets, max_steps
        self.masked = bool(cfg.network.action_mask)
        self.critic = TwinCritic(model)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.masac.alpha_init), requires_grad=True)
        self.actor_optimizer = adam(model.actor.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
        self.critic_optimizer = adam(self.critic.parameters(), lr=cfg.critic_lr, eps=cfg.adam_eps)
        self.alpha_optimizer = adam([self.log_alpha], lr=cfg.masac.alpha_lr, eps=cfg.adam_eps)
        self.gradient_steps = 0

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    # ------------------------------------------------------------------ acting
    def act(self, inputs: dict[str, torch.Tensor], generator: torch.Generator, env_steps: int) -> torch.Tensor:
        """int64 [B, U] moves sampled from the actor's (masked) distribution."""
        with torch.no_grad():
            logits = self.model.logits_of(inputs)
        probabilities = torch.softmax(logits, dim=-1).reshape(-1, N_ACTIONS)
        return torch.multinomial(probabilities, 1, generator=generator).reshape(logits.shape[:-1])

    # ------------------------------------------------------------------ learning
    def _inputs(self, observation: dict[str, torch.Tensor], found: torch.Tensor, steps: torch.Tensor) -> dict:
        scalars = critic_scalars(found, steps, self.n_targets, self.max_steps)
        return self.model.prepare(observation["grid"], observation.get("pheromone"), observation["state"], scalars,
                                  observation.get("goal_hint"))

    def _policy(self, inputs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Probabilities and log-probabilities float32 [K, U, 4]; refused moves have probability 0."""
        log_probs = F.log_softmax(self.model.logits_of(inputs), dim=-1)
        return log_probs.exp(), log_probs

    def targets(self, batch: Batch) -> torch.Tensor:
        """float32 [K, U]: each agent's n-step return plus the discounted soft value of the next state."""
        inputs = self._inputs(batch.next_observation, batch.next_found, batch.next_steps)
        with torch.no_grad():
            probabilities, log_probs = self._policy(inputs)
            q1, q2 = self.target_critic(inputs)
            # Refused moves have probability 0; zeroing their terms keeps 0 * (-1e9) out of the sum.
            soft = probabilities * (torch.minimum(q1, q2) - self.alpha * log_probs)
            value = soft.masked_fill(probabilities == 0, 0.0).sum(dim=-1)
        return batch.returns + batch.discount[:, None] * value

    def learn(self, batch: Batch) -> dict[str, float]:
        """One gradient step of the critics, the actor and the temperature on ``batch``."""
        target = self.targets(batch)
        inputs = self._inputs(batch.observation, batch.found, batch.steps)
        q1, q2 = self.critic(inputs)
        taken = batch.actions.unsqueeze(-1)
        critic_loss = F.mse_loss(q1.gather(-1, taken).squeeze(-1), target) + \
            F.mse_loss(q2.gather(-1, taken).squeeze(-1), target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_norm = clip_grad_norm(self.critic.parameters(), self.cfg.offpolicy.max_grad_norm)
        self.critic_optimizer.step()

        probabilities, log_probs = self._policy(inputs)
        with torch.no_grad():
            q = torch.minimum(q1, q2).detach()
        live = probabilities > 0
        inside = (probabilities * (self.alpha * log_probs - q)).masked_fill(~live, 0.0)
        actor_loss = inside.sum(dim=-1).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        actor_norm = clip_grad_norm(self.model.actor.parameters(), self.cfg.offpolicy.max_grad_norm)
        self.actor_optimizer.step()

        entropy = -(probabilities * log_probs).masked_fill(~live, 0.0).sum(dim=-1).detach()    # [K, U]
        allowed = allowed_moves(inputs, self.masked).sum(dim=-1).float()
        target_entropy = self.cfg.masac.target_entropy_ratio * allowed.log()
        if self.cfg.masac.autotune_alpha:
            alpha_loss = (self.log_alpha * (entropy - target_entropy)).mean()
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_optimizer.step()
        self.gradient_steps += 1
        update_targets([(self.critic, self.target_critic)], self.cfg.offpolicy, self.gradient_steps)
        return {"loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach()),
                "entropy": float(entropy.mean()), "alpha": float(self.alpha),
                "q_total": float((probabilities.detach() * q).sum(dim=-1).mean()),  # the policy's value, per agent
                "grad_norm": float(critic_norm), "grad_norm_actor": float(actor_norm)}

    def named_parameters(self):
        """The trained weights (actor, critics, temperature), for the trainer's finiteness check."""
        yield from self.model.named_parameters(prefix="model")
        yield from self.critic.named_parameters(prefix="critic")
        yield "log_alpha", self.log_alpha

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "critic": self.critic.state_dict(),
                "target_critic": self.target_critic.state_dict(), "log_alpha": self.log_alpha.detach().clone(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "alpha_optimizer": self.alpha_optimizer.state_dict(), "gradient_steps": self.gradient_steps}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.gradient_steps = int(state["gradient_steps"])
