"""QMIX (Rashid et al. 2018) on piloc's models: per-agent Q networks mixed monotonically.

* **Agent Q network**: the actor of the chosen model (``model=egocentric`` or
  ``model=paper``), its four outputs read as Q-values of the moves instead
  of logits; one network shared by all agents, as the actor is in MAPPO.
  With ``train.network.action_mask`` the refused moves (own obstacles, off
  the grid) are never chosen, neither by the greedy nor by the random part
  of epsilon-greedy, and never bootstrap.
* **Mixer**: TorchRL's :class:`torchrl.modules.QMixer` (hypernetworks with
  absolute-valued weights, so dQ_tot/dQ_i >= 0), conditioned on a compact
  view of the global state: the state's 4 planes averaged over
  ``train.qmix.state_block`` blocks (15x15 per plane on 60x60 maps), plus the
  fraction of targets left and the step count.
* **Targets**: the team reward (the sum over agents of their rewards),
  n-step returns from the replay buffer, double Q-learning (the online
  network picks the next moves, the target network values them), target
  networks by Polyak averaging or hard copies (``train.offpolicy``).

Execution is decentralised: the shipped policy is the agent Q network
alone, acting greedily. The paper does not describe its QMIX; this one is
the pymarl recipe with the settings of ``train.qmix`` and ``train.offpolicy``.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from piloc.train.config import TrainConfig
from piloc.train.egocentric import critic_scalars
from piloc.train.optim import adam, clip_grad_norm
from piloc.train.replay import Batch

N_ACTIONS = 4


def mixer_state(state: torch.Tensor, found: torch.Tensor, steps: torch.Tensor, block: int, n_targets: int,
                max_steps: int) -> torch.Tensor:
    """float32 [K, D]: the mixer's view of the global state.

    Args:
        state: uint8 [K, 4, N, N] global states; found, steps: int [K].
    Returns:
        the planes averaged over ``block`` x ``block`` cells (scaled to 0..1),
        flattened, then the two critic scalars: D = 4 * ceil(N / block)^2 + 2.
    """
    planes = F.avg_pool2d(state.float() * (1.0 / 255.0), block, ceil_mode=True)
    return torch.cat([planes.flatten(1), critic_scalars(found, steps, n_targets, max_steps)], dim=1)


def allowed_moves(inputs: dict[str, torch.Tensor], masked: bool) -> torch.Tensor:
    """bool [K, U, 4]: the moves an agent may take (all of them without masking, and where none is allowed)."""
    mask = inputs["mask"] if masked else torch.ones_like(inputs["mask"])
    return mask | ~mask.any(dim=-1, keepdim=True)


def greedy(q: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """int64 [K, U]: the allowed move with the highest Q."""
    return q.masked_fill(~allowed, float("-inf")).argmax(dim=-1)


def random_allowed(allowed: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """int64 [K, U]: a move drawn uniformly among the allowed ones."""
    weights = allowed.float().reshape(-1, allowed.shape[-1])
    return torch.multinomial(weights, 1, generator=generator).reshape(allowed.shape[:-1])


class QmixLearner:
    """The QMIX agent network, mixer, their targets and optimiser (module doc).

    Args:
        model: a freshly built model (:func:`piloc.train.models.build_model`);
            its actor is the agent Q network, its critic is not used.
        cfg: the run's train settings; n_agents, n_targets, max_steps and
            grid_side describe the world.
    """

    kind = "qmix"
    #: Validation plays the greedy policy (QMIX's outputs are values, not probabilities).
    deterministic = True

    def __init__(self, model: nn.Module, cfg: TrainConfig, n_agents: int, n_targets: int, max_steps: int,
                 grid_side: int):
        from torchrl.modules import QMixer

        self.model, self.cfg = model, cfg
        self.n_agents, self.n_targets, self.max_steps = n_agents, n_targets, max_steps
        self.masked = bool(cfg.network.action_mask)
        side = -(-grid_side // cfg.qmix.state_block)
        self.state_dim = 4 * side * side + 2
        self.mixer = QMixer(state_shape=(self.state_dim,), mixing_embed_dim=cfg.qmix.mixing_embed,
                            n_agents=n_agents, device="cpu")
        self.target_model = copy.deepcopy(model).requires_grad_(False)
        self.target_mixer = copy.deepcopy(self.mixer).requires_grad_(False)
        self.parameters = [*model.actor.parameters(), *self.mixer.parameters()]
        self.optimizer = adam(self.parameters, lr=cfg.lr, eps=cfg.adam_eps)
        self.gradient_steps = 0

    # ------------------------------------------------------------------ acting
    def epsilon(self, env_steps: int) -> float:
        q = self.cfg.qmix
        fraction = min(1.0, env_steps / q.epsilon_env_steps)
        return q.epsilon_start + fraction * (q.epsilon_end - q.epsilon_start)

    def act(self, inputs: dict[str, torch.Tensor], generator: torch.Generator, env_steps: int) -> torch.Tensor:
        """int64 [B, U] epsilon-greedy moves among the allowed ones."""
        with torch.no_grad():
            q = self.model.logits_of(inputs)
        allowed = allowed_moves(inputs, self.masked)
        explore = torch.rand(q.shape[:-1], generator=generator) < self.epsilon(env_steps)
        return torch.where(explore, random_allowed(allowed, generator), greedy(q, allowed))

    # ------------------------------------------------------------------ learning
    def _inputs(self, observation: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        # The agent network reads each agent's own observation; grid [K, U, 3, N, N] has the agents axis.
        return self.model.prepare(observation["grid"], observation.get("pheromone"),
                                  goal_hint=observation.get("goal_hint"))

    def targets(self, batch: Batch) -> torch.Tensor:
        """float32 [K]: the n-step team return plus the discounted target Q_tot of the next state."""
        next_inputs = self._inputs(batch.next_observation)
        allowed = allowed_moves(next_inputs, self.masked)
        with torch.no_grad():
            target_q = self.target_model.logits_of(next_inputs)
            chooser = self.model.logits_of(next_inputs) if self.cfg.qmix.double_q else target_q
            next_moves = greedy(chooser, allowed)
            next_q = target_q.gather(-1, next_moves.unsqueeze(-1))                       # [K, U, 1]
            state = mixer_state(batch.next_observation["state"], batch.next_found, batch.next_steps,
                                self.cfg.qmix.state_block, self.n_targets, self.max_steps)
            next_total = self.target_mixer(next_q, state).squeeze(-1)
        return batch.returns.sum(dim=1) + batch.discount * next_total

    def learn(self, batch: Batch) -> dict[str, float]:
        """One gradient step on ``batch``; returns its loss, mean Q_tot and gradient norm."""
        target = self.targets(batch)
        inputs = self._inputs(batch.observation)
        q = self.model.logits_of(inputs)
        chosen = q.gather(-1, batch.actions.unsqueeze(-1))                               # [K, U, 1]
        state = mixer_state(batch.observation["state"], batch.found, batch.steps, self.cfg.qmix.state_block,
                            self.n_targets, self.max_steps)
        total = self.mixer(chosen, state).squeeze(-1)
        loss = F.mse_loss(total, target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = clip_grad_norm(self.parameters, self.cfg.offpolicy.max_grad_norm)
        self.optimizer.step()
        self.gradient_steps += 1
        self.update_targets()
        return {"loss": float(loss.detach()), "q_total": float(total.detach().mean()), "grad_norm": float(norm)}

    def update_targets(self) -> None:
        update_targets([(self.model.actor, self.target_model.actor), (self.mixer, self.target_mixer)],
                       self.cfg.offpolicy, self.gradient_steps)

    def named_parameters(self):
        """The trained weights (agent network and mixer), for the trainer's finiteness check."""
        yield from self.model.named_parameters(prefix="model")
        yield from self.mixer.named_parameters(prefix="mixer")

    # ------------------------------------------------------------------ state
    def modules(self) -> dict[str, nn.Module]:
        return {"model": self.model, "mixer": self.mixer, "target_model": self.target_model,
                "target_mixer": self.target_mixer}

    def state_dict(self) -> dict:
        return {**{name: module.state_dict() for name, module in self.modules().items()},
                "optimizer": self.optimizer.state_dict(), "gradient_steps": self.gradient_steps}

    def load_state_dict(self, state: dict) -> None:
        for name, module in self.modules().items():
            module.load_state_dict(state[name])
        self.optimizer.load_state_dict(state["optimizer"])
        self.gradient_steps = int(state["gradient_steps"])


def update_targets(pairs, cfg, gradient_steps: int) -> None:
    """Move each ``(online, target)`` module pair's target: Polyak by ``cfg.tau``, or a hard copy every N steps."""
    with torch.no_grad():
        for online, target in pairs:
            if cfg.target_update == "hard":
                if gradient_steps % cfg.target_update_every == 0:
                    target.load_state_dict(online.state_dict())
            else:
                for theirs, mine in zip(target.parameters(), online.parameters()):
                    theirs.lerp_(mine, cfg.tau)
