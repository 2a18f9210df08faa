"""The egocentric actor-critic (``model=egocentric`` and the models built on it): views centred on the agent.

The paper's network (:mod:`piloc.train.network`) reads whole 60x60 maps in
map coordinates, so the same corridor looks different at every position and
the network must learn each one; it also only runs on 60x60 maps. This model
reads two views cut around the agent instead:

* a **local view**, the ``(2r+1) x (2r+1)`` cells around it (``r`` =
  ``local_radius``, 10 by default), channels last:
  free, obstacle (cells off the grid count as obstacles), staleness
  (time-mark code / 250 on seen free cells), own trail (code / 255) and,
  when the observation has it, the pheromone window (/ P_max) in the centre;
* a **coarse view** of the whole map: means over ``block`` x ``block`` cells
  (4) in a ``window`` x ``window`` grid of blocks (31) aligned on the agent,
  of the free, obstacle and staleness channels: where the unknown and the
  stale parts of the map lie, at any distance.

Each view goes through 3x3 convolutions (by default 16, 32, 32 channels;
local strides 1, 2, 2: 21 -> 21 -> 11 -> 6 cells; coarse strides 2, 2, 2:
31 -> 16 -> 8 -> 4 blocks), is flattened and mapped to ``features`` (256)
units; the two are concatenated, then a ``hidden`` (256) layer and the
output layer. About 0.6 M parameters each for the actor and the critic.
The default model, ``egocentric-lean``, is cheaper: local strides 2, 2, 1
(21 -> 11 -> 6 -> 6 cells) and 128 features per view, 5.96 MFLOP per
agent-sample forward (actor and critic) against 9.75. Inputs never
depend on the map size, so a policy trained on 60x60 maps runs on 40x40 or
80x80 maps (the coarse view then covers a smaller or larger share of the map).

With ``frontier_channel`` (``model=egocentric-frontier-hint-bias``) each
actor view gains a frontier channel (:mod:`piloc.train.view_kernels`): the
known-free cells beside unknown ones, where the team has not looked yet.

With ``plan_hint`` (``model=egocentric-hint``) the actor also reads the
plan hint of :mod:`piloc.train.plan_hint`, a one-hot first move of a
shortest path on the agent's own map to its nearest frontier (or stalest
cell), concatenated with the two views' features. With ``plan_hint_bias``
(``model=egocentric-hint-bias``) a learned weight, starting at that value,
also adds the one-hot hint to the logits (:class:`HintBiasedNet`): training
then starts from "mostly follow the hint" rather than from uniform moves.
With ``plan_hint_source=frontier-goal`` (``model=egocentric-lean-goal``) the
hint is not searched here but read from the observation's ``goal_hint``:
the next move of the Frontier planner that the environment runs beside the
policy (:mod:`piloc.env.goal_hint`), with a goal held until it is seen and
claims between agents that can talk. With ``plan_hint_from`` above 0
(``model=egocentric-lean-goal-late``) the environment shows that hint only
from that episode step on; until then, and for an agent the planner gives
no goal, the actor reads the own-map hint searched here, as the default
model does, so its early play keeps the default's guidance. With
``plan_hint_flag`` (``model=egocentric-lean-goal-switch``) the actor also
reads which of the two hints it has (1: the planner's move, 0: its own
map's) and weighs each with its own learned weight, so the one network can
follow the planner closely in the late part and play its own game early.

The critic (centralised training) reads the same two views cut from the
**global state** around each agent: the union of all agents' maps, every
agent's cell and the full pheromone field, plus the agent's own trail (so it
knows which agent it values) and, with ``critic_scalars``, two numbers: the
fraction of targets still to find and the step count / ``world.max_steps``.
``critic_input=local`` (IPPO) gives the critic the actor's inputs instead,
with its own weights.

Shapes with ``E`` environment-samples, ``U`` agents, ``S = 2r + 1``, ``W``
the coarse window: prepared inputs (:meth:`EgocentricActorCritic.prepare`)
``local`` float32 [E, U, S, S, C], ``coarse`` [E, U, W, W, C'] (C' = 3, 4 with
the frontier channel), ``mask`` bool
[E, U, 4], and for a state critic ``state_local`` [E, U, S, S, 6],
``state_coarse`` [E, U, W, W, 5], ``scalars`` [E, 2], and with ``plan_hint``
``hint`` [E, U, 4] (with ``plan_hint_flag`` also ``hint_shown`` [E, U, 1]). Channels-last views of
NCHW tensors are the memory format in which oneDNN's convolutions are fast.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from piloc.train import features as feat
from piloc.train import plan_hint as planning
from piloc.train import view_kernels as views
from piloc.train.config import EgocentricModelConfig, NetworkConfig
from piloc.train.device import module_device, moved

N_ACTIONS = 4


def _init(layer: nn.Module, gain: float = math.sqrt(2.0)) -> nn.Module:
    """Orthogonal weights and zero biases (CleanRL's layer_init)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ViewEncoder(nn.Module):
    """3x3 convs (ReLU after each), flatten, FC to ``features`` (ReLU).

    Input: float32 [K, S, S, C] (channels last); output float32 [K, features].
    """

    def __init__(self, in_channels: int, side: int, channels: tuple[int, ...], strides: tuple[int, ...],
                 features: int):
        super().__init__()
        widths = [in_channels, *channels]
        self.convs = nn.ModuleList(_init(nn.Conv2d(a, b, 3, stride=s, padding=1))
                                   for a, b, s in zip(widths[:-1], widths[1:], strides))
        for stride in strides:
            side = (side - 1) // stride + 1
        self.flat = channels[-1] * side * side
        self.fc = _init(nn.Linear(self.flat, features))

    def forward(self, view: torch.Tensor) -> torch.Tensor:
        x = view.permute(0, 3, 1, 2)  # a channels-last NCHW view: no copy
        for conv in self.convs:
            x = conv(x).relu_()  # in place: a conv's backward does not need its output
        # Flatten in the channels-last order the convs wrote (no copy). Flattening
        # the NCHW view would copy, and its gradient would come back in the other
        # memory format, where ReLU's backward runs ten times slower.
        return self.fc(x.permute(0, 2, 3, 1).flatten(1)).relu_()


class EgoNet(nn.Module):
    """Local and coarse view encoders, concatenated (with optional scalars), a hidden layer, an output layer."""

    def __init__(self, local_channels: int, coarse_channels: int, scalars: int, out: int, out_gain: float,
                 cfg: EgocentricModelConfig):
        super().__init__()
        side = 2 * cfg.local_radius + 1
        self.local = ViewEncoder(local_channels, side, tuple(cfg.local_channels), tuple(cfg.local_strides),
                                 cfg.features)
        self.coarse = ViewEncoder(coarse_channels, cfg.coarse_window, tuple(cfg.coarse_channels),
                                  tuple(cfg.coarse_strides), cfg.features)
        self.hidden = _init(nn.Linear(2 * cfg.features + scalars, cfg.hidden))
        self.out = _init(nn.Linear(cfg.hidden, out), out_gain)

    def features(self, local: torch.Tensor, coarse: torch.Tensor, scalars: torch.Tensor | None = None) -> torch.Tensor:
        """The hidden layer's output, float32 [K, hidden] (the output layer's input)."""
        parts = [self.local(local), self.coarse(coarse)]
        if scalars is not None:
            parts.append(scalars.to(parts[0].dtype))
        return self.hidden(torch.cat(parts, dim=1)).relu_().float()

    def forward(self, local: torch.Tensor, coarse: torch.Tensor, scalars: torch.Tensor | None = None) -> torch.Tensor:
        hidden = self.features(local, coarse, scalars)
        # The output layer runs in float32 even under bfloat16 autocast: PPO's
        # probability ratios compare logits of two passes, and bfloat16 logits
        # would add rounding noise of a few percent to every ratio.
        with torch.autocast(hidden.device.type, enabled=False):
            return self.out(hidden)


class HintBiasedNet(EgoNet):
    """An actor :class:`EgoNet` that also adds ``hint_weight * hint`` to its logits.

    The hint (float32 [K, 4], one-hot or zeros) is the network's scalar input
    as well. ``hint_weight`` is one learned float32 scalar; the output layer
    starts near zero (gain 0.01), so at first the logits are the weighted hint.

    With ``plan_hint_flag`` the scalar input is float32 [K, 5]: the hint, then
    ``shown`` (1 where the hint is the planner's move, 0 where it is the
    own-map hint), and the planner's hint is weighed with a second learned
    scalar, ``goal_hint_weight``, which starts where ``hint_weight`` does.

    With ``plan_hint_late_head`` the samples shown the planner's move also
    get their own output layer, ``out_late``, which reads the hidden layer
    through a stop-gradient: whatever trains it (the imitation term) moves
    only it and ``goal_hint_weight``, never the layers the early play uses.
    """

    def __init__(self, local_channels: int, coarse_channels: int, cfg: EgocentricModelConfig):
        self.flagged = bool(cfg.plan_hint_flag)
        super().__init__(local_channels, coarse_channels, planning.N_MOVES + int(self.flagged), N_ACTIONS, 0.01, cfg)
        self.hint_weight = nn.Parameter(torch.tensor(float(cfg.plan_hint_bias)))
        if self.flagged:
            self.goal_hint_weight = nn.Parameter(torch.tensor(float(cfg.plan_hint_bias)))
        self.late_head = bool(cfg.plan_hint_late_head)
        if self.late_head:
            self.out_late = _init(nn.Linear(cfg.hidden, N_ACTIONS), 0.01)

    def forward(self, local: torch.Tensor, coarse: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        hint = scalars[:, :planning.N_MOVES].float()
        if not self.flagged:
            return super().forward(local, coarse, scalars) + self.hint_weight * hint
        shown = scalars[:, planning.N_MOVES:].float()                                    # [K, 1]
        if not self.late_head:
            weight = self.hint_weight * (1.0 - shown) + self.goal_hint_weight * shown
            return super().forward(local, coarse, scalars) + weight * hint
        hidden = self.features(local, coarse, scalars)
        with torch.autocast(hidden.device.type, enabled=False):  # float32 logits, as in EgoNet.forward
            early = self.out(hidden) + self.hint_weight * hint
            late = self.out_late(hidden.detach()) + self.goal_hint_weight * hint
        return torch.where(shown > 0, late, early)

    def late_head_parameters(self) -> list[nn.Parameter]:
        """What only the late samples train with ``plan_hint_late_head``: ``out_late`` and ``goal_hint_weight``."""
        return [*self.out_late.parameters(), self.goal_hint_weight] if self.late_head else []


def _flat(x: torch.Tensor) -> torch.Tensor:
    """[E, U, ...] -> [E*U, ...] (a view)."""
    return x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])


class EgocentricActorCritic(nn.Module):
    """The shared egocentric actor and critic (module doc).

    Args:
        window: pheromone window side ``l``, or None when the observation has no pheromone.
        pheromone_scale: divides the raw pheromone (P_max, ``world.pheromone_max``).
        cfg: the network settings (``cfg.model == "egocentric"``).

    The same interface as the paper's :class:`~piloc.train.network.ActorCritic`:
    :meth:`prepare` then :meth:`logits_of` / :meth:`value_of`, or
    :meth:`logits` / :meth:`value` on raw observations.
    """

    def __init__(self, window: int | None, pheromone_scale: float, cfg: NetworkConfig):
        super().__init__()
        cfg.validate()
        self.cfg, ego = cfg, cfg.egocentric
        self.window, self.pheromone_scale = window, float(pheromone_scale)
        self.radius = ego.local_radius
        self.frontier = bool(ego.frontier_channel)
        local_channels, coarse_channels = views.actor_channels(window is not None, self.frontier)
        self.uses_hint = bool(ego.plan_hint)
        self.hint_source = ego.plan_hint_source if self.uses_hint else None
        #: The first episode step whose goal hint the environment shows this actor (0: all).
        self.hint_from = int(ego.plan_hint_from) if self.hint_source == "frontier-goal" else 0
        #: Whether the goal hint's goals are chosen afresh when it is first shown (plan_hint_fresh).
        self.hint_fresh = bool(ego.plan_hint_fresh)  # validate() has checked it comes with plan_hint_from
        #: Whether the goal hint is shown only where its goal is a frontier (plan_hint_frontier_only).
        self.hint_frontier_only = bool(ego.plan_hint_frontier_only)
        #: Whether the actor also reads which kind of hint it has (plan_hint_flag).
        self.hint_flag = bool(ego.plan_hint_flag)
        hint_inputs = planning.N_MOVES if self.uses_hint else 0
        if self.uses_hint and ego.plan_hint_bias:
            self.actor = HintBiasedNet(local_channels, coarse_channels, ego)
        else:
            self.actor = EgoNet(local_channels, coarse_channels, hint_inputs, N_ACTIONS, 0.01, ego)
        self.critic_input = cfg.critic_input
        self.reads_state = cfg.critic_input == "state"
        scalars = 2 if (cfg.critic_scalars and self.reads_state) else 0
        if self.reads_state:
            # free, obstacle, staleness, agents, pheromone, own trail | free, obstacle, staleness, agents, pheromone
            self.critic = EgoNet(6, 5, scalars, 1, 1.0, ego)
        elif cfg.critic_input == "local":
            self.critic = EgoNet(local_channels, coarse_channels, hint_inputs + int(self.hint_flag), 1, 1.0, ego)
        else:
            raise ValueError(f"model=egocentric supports critic_input 'state' or 'local', not {cfg.critic_input!r}")
        self.uses_scalars = scalars > 0

    # ------------------------------------------------------------------ inputs
    def prepare(self, grid: torch.Tensor, pheromone: torch.Tensor | None = None, state: torch.Tensor | None = None,
                scalars: torch.Tensor | None = None, goal_hint: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The network's inputs for an observation.

        Args:
            grid: uint8 [E, U, 3, N, N]; pheromone: float32 [E, U, l, l] or None;
            state: uint8 [E, 4, N, N], or None to prepare only what the actor
                (and a "local" critic) reads;
            scalars: float32 [E, 2] (:func:`critic_scalars`), read with a state
                when ``critic_scalars`` is on.
            goal_hint: float32 [E, U, 4], the observation's ``goal_hint``; read
                (and required) when ``plan_hint_source`` is "frontier-goal".
        Returns:
            the tensors of the module doc, each with the environment-sample axis first.
        """
        ego = self.cfg.egocentric
        e, u, _, n, _ = grid.shape
        flat = grid.reshape(e * u, 3, n, n)
        rows, cols = feat.agent_cells(flat[:, 2])                                     # [E*U]
        cells = torch.stack([rows, cols], dim=1).to(torch.int32)
        if self.window is not None and pheromone is None:
            raise ValueError("this network reads the pheromone window but the observation has no 'pheromone'")
        scent = None if self.window is None else pheromone.reshape(e * u, *pheromone.shape[-2:])
        local, coarse = views.actor_views(flat, cells, scent, self.radius, ego.coarse_window, ego.coarse_block,
                                          self.pheromone_scale, self.frontier)
        inputs = {
            "local": local.reshape(e, u, *local.shape[1:]),
            "coarse": coarse.reshape(e, u, *coarse.shape[1:]),
            "mask": feat.action_mask(flat[:, 0], rows, cols).reshape(e, u, N_ACTIONS),
        }
        if self.hint_source == "frontier-goal":
            if goal_hint is None:
                raise ValueError("this model reads the Frontier goal hint (plan_hint_source=frontier-goal) but the "
                                 "observation has no 'goal_hint': build the env from a config with that model "
                                 "(piloc.env.build.make_env adds it)")
            # A copy: the observation's tensor is the env's buffer, rewritten by the next step.
            hint = goal_hint.reshape(e, u, planning.N_MOVES).to(torch.float32, copy=True)
            if self.hint_from:
                # Before the goal hint is shown (all zeros), the own-map hint guides the actor.
                own = planning.plan_hints(flat, cells).reshape(e, u, planning.N_MOVES).to(hint.device)
                shown = hint.sum(-1, keepdim=True) > 0                                   # [E, U, 1]
                hint = torch.where(shown, hint, own)
                if self.hint_flag:
                    inputs["hint_shown"] = shown.to(torch.float32)
            inputs["hint"] = hint
        elif self.uses_hint:
            inputs["hint"] = planning.plan_hints(flat, cells).reshape(e, u, planning.N_MOVES)
        if state is not None and self.reads_state:
            local, coarse = views.state_views(state, grid, cells, self.radius, ego.coarse_window, ego.coarse_block)
            inputs["state_local"] = local.reshape(e, u, *local.shape[1:])
            inputs["state_coarse"] = coarse.reshape(e, u, *coarse.shape[1:])
            if self.uses_scalars:
                if scalars is None:
                    raise ValueError("critic_scalars is on: give prepare() the scalars (critic_scalars())")
                inputs["scalars"] = scalars.to(torch.float32)
        return inputs

    # ------------------------------------------------------------------ heads
    def logits_of(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Actor logits float32 [E, U, 4]; masked moves get :data:`MASKED_LOGIT` when ``action_mask`` is on."""
        local = inputs["local"]
        e, u = local.shape[:2]
        logits = self.actor(*self._actor_inputs(inputs)).reshape(e, u, N_ACTIONS).float()
        return feat.apply_mask(logits, inputs["mask"]) if self.cfg.action_mask else logits

    def planner_hint_logits(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The planner's hint term of the logits: ``goal_hint_weight * hint`` where it is shown, else 0.

        float32 [E, U, 4]; :meth:`logits_of` includes it. Only an actor with
        ``plan_hint_flag`` and ``plan_hint_bias`` has it (train.imitation_teaches=hint-weight).
        """
        if not (self.hint_flag and isinstance(self.actor, HintBiasedNet)):
            raise ValueError("planner_hint_logits needs an actor with a learned planner-hint weight "
                             "(plan_hint_flag=true and plan_hint_bias above 0)")
        return self.actor.goal_hint_weight * inputs["hint_shown"].float() * inputs["hint"].float()

    def _actor_inputs(self, inputs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """What the actor's network (and a "local" critic's) takes: the flattened views, then its scalars.

        The scalars are the hint if it reads one, followed by ``hint_shown``
        with ``plan_hint_flag`` (float32 [E*U, 4] or [E*U, 5]).
        """
        flat_views = (_flat(inputs["local"]), _flat(inputs["coarse"]))
        if not self.uses_hint:
            return flat_views
        if self.hint_flag:
            return (*flat_views, _flat(torch.cat([inputs["hint"], inputs["hint_shown"]], dim=-1)))
        return (*flat_views, _flat(inputs["hint"]))

    def value_of(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Critic values float32 [E, U] (normaliser units)."""
        if self.reads_state:
            local = inputs.get("state_local")
            if local is None:
                raise ValueError("critic_input='state' reads the global state, but none was prepared")
            e, u = local.shape[:2]
            scalars = inputs.get("scalars")
            if scalars is not None:
                scalars = scalars[:, None, :].expand(e, u, scalars.shape[-1]).reshape(e * u, -1)
            value = self.critic(_flat(local), _flat(inputs["state_coarse"]), scalars)
        else:
            local = inputs["local"]
            e, u = local.shape[:2]
            value = self.critic(*self._actor_inputs(inputs))
        return value.reshape(e, u).float()

    def logits(self, grid: torch.Tensor, pheromone: torch.Tensor | None,
               goal_hint: torch.Tensor | None = None) -> torch.Tensor:
        """Actor logits float32 [E, U, 4] for ``grid`` uint8 [E, U, 3, N, N], ``pheromone`` [E, U, l, l].

        ``goal_hint`` float32 [E, U, 4] is the observation's, read by a model
        with ``plan_hint_source=frontier-goal``. The views are cut on the
        observation's device and computed on the model's.
        """
        return self.logits_of(moved(self.prepare(grid, pheromone, goal_hint=goal_hint), module_device(self)))

    def value(self, grid: torch.Tensor, pheromone: torch.Tensor | None, state: torch.Tensor | None,
              scalars: torch.Tensor | None = None) -> torch.Tensor:
        """Critic values float32 [E, U] (normaliser units) for an observation."""
        return self.value_of(moved(self.prepare(grid, pheromone, state, scalars), module_device(self)))


def critic_scalars(targets_found: torch.Tensor, steps: torch.Tensor, n_targets: int, max_steps: int) -> torch.Tensor:
    """float32 [E, 2]: fraction of targets still to find, and steps / ``max_steps``.

    Args:
        targets_found: int [E]; steps: int [E] (the episode's step count).
    """
    left = 1.0 - targets_found.to(torch.float32) / float(n_targets)
    return torch.stack([left, steps.to(torch.float32) / float(max_steps)], dim=1)
