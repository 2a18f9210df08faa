"""The PILOC actor-critic network (paper 4.6), laid out for speed on a few CPU cores.

One actor and one critic, each shared by all agents. Shapes below use the
defaults (:class:`~piloc.train.config.NetworkConfig`) on a 60x60 world, with
``M`` agent-samples and ``E`` environment-samples (``M = E * U``).

Map encoder (one per input map; the paper's "convolutional module" then
"feature extraction module")::

    uint8 [M, 2, 60, 60]  map + position trail, scaled to [0, 1]
    conv 4x4 stride 4 (patchify)            -> [M, 16, 15, 15]
    max-pool 2x2 (ceil), ReLU               -> [M, 16,  8,  8]
    conv 3x3 pad 1, ReLU                    -> [M, 32,  8,  8]
    reshape to channels x positions         -> [M, 32, 64]
    FC along positions (64 -> 16), ReLU     -> [M, 32, 16]
    transpose, FC along channels (32 -> 32), ReLU -> [M, 16, 32] -> flatten 512

Pheromone encoder: the same with a 3x3 stride-1 first conv on the 11x11
window (raw pheromone / P_max): [M, 1, 11, 11] -> conv 16 -> pool -> [M, 16, 6, 6]
-> conv 16 -> FC positions 36 -> 8 -> FC channels 16 -> 128 features. It is
left out when the observation has no ``pheromone`` key (the "-ph" ablation).

Actor (integration module = channel concatenation, then the output layer)::

    [M_o + trail] 512 ++ [M_e + trail] 512 ++ [O_ph] 128 = 1152
    FC 1152 -> 128, ReLU, FC 128 -> 4 logits (Categorical over left, up, right, down)

Critic, by ``critic_input``:

* ``"state"`` (CTDE, the default): the global state uint8 [E, 4, 60, 60]
  through a map encoder's conv layers once per *environment*
  (-> [E, 32, 8, 8]); each agent then adds a learned vector at its own cell
  of that 8x8 grid and runs the two FC layers itself, so per-agent rewards
  get per-agent values while the costly convs are shared by the agents of
  one environment. -> 512 features.
* ``"local"`` (IPPO): the agent's own observation through its own encoders
  (separate weights from the actor's) -> 1152 features; ``state`` is never read.
* ``"state+local"``: both, concatenated (1664 features).

then FC -> 128, ReLU, FC 128 -> 1 value per agent.

The paper's feature extraction module says "reshaped, FC, transposed, FC
along the new axis"; here the natural reshape of a conv output,
channels x positions, gets the first FC along positions and the second
along channels.

Why this layout (measured with 2 torch threads on the project's CPU): a
conv stack at full 60x60 resolution costs about 10x more than this whole
encoder. The 4x4 stride-4 "patchify" conv reads the maps in plain NCHW
memory (transposing a 2-4 channel map costs more than the conv); its
output goes to channels-last memory, where oneDNN's max-pool and 3x3 conv
are several times faster than in NCHW; a 4-channel input runs as two
2-channel convs (oneDNN's 4-channel NCHW kernel is about 5x slower); the
FC layers read the channels-last features without any copy. Forward FLOPs
per agent-sample (:func:`flops_per_sample`): about 2.35 M for the actor and
0.76 M for the critic, whose convs are shared by the U agents of an
environment; about 8.6 MFLOP forward and backward together.
``python -m piloc.train.bench`` measures the rates.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from piloc.train.config import NetworkConfig

N_ACTIONS = 4


def _init(layer: nn.Module, gain: float = math.sqrt(2.0)) -> nn.Module:
    """Orthogonal weights and zero biases (CleanRL's layer_init)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def to_channels_last(x: torch.Tensor) -> torch.Tensor:
    return x.contiguous(memory_format=torch.channels_last)


class MapEncoder(nn.Module):
    """Convs and pooling, then an FC along positions and an FC along channels.

    Args:
        in_channels: channels of the input map.
        size: side of the (square) input.
        patch: first conv kernel and stride; 1 means a 3x3 stride-1 conv.
        channels: output channels of the two convs.
        mixed_channels, mixed_positions: widths of the two FC layers.
        input_scale: multiplies the raw input (1/255 for uint8 maps, 1/P_max for pheromone).
    """

    def __init__(self, in_channels: int, size: int, patch: int, channels: tuple[int, int],
                 mixed_channels: int, mixed_positions: int, input_scale: float = 1.0 / 255.0):
        super().__init__()
        self.input_scale = float(input_scale)
        c1, c2 = channels
        if patch > 1:
            if size < patch:
                raise ValueError(f"a {size}x{size} map is smaller than the {patch}x{patch} patch (train.network.patch)")
            first = nn.Conv2d(in_channels, c1, kernel_size=patch, stride=patch)
            side = size // patch
        else:
            first = nn.Conv2d(in_channels, c1, kernel_size=3, padding=1)
            side = size
        side = -(-side // 2)  # max-pool 2x2, ceil mode
        self.first = _init(first)
        # ReLU after the pooling: max-pool and ReLU commute, and the ReLU then
        # touches a quarter of the values.
        self.rest = nn.Sequential(
            nn.MaxPool2d(2, ceil_mode=True), nn.ReLU(inplace=True),
            _init(nn.Conv2d(c1, c2, kernel_size=3, padding=1)), nn.ReLU(inplace=True),
        )
        self.side = side
        self.conv_channels = c2
        self.mix_channels = _init(nn.Linear(c2, mixed_channels))
        self.mix_positions = _init(nn.Linear(side * side, mixed_positions))
        self.out_features = mixed_channels * mixed_positions

    def conv(self, channels: list[torch.Tensor]) -> torch.Tensor:
        """The convs and pooling: ``in_channels`` maps [K, S, S] -> float [K, c2, side, side].

        Args:
            channels: the input maps in raw units (uint8 codes or float), views
                are fine; ``input_scale`` (1/255 for maps) is folded into the
                first conv's weights, so each map is converted to float once.
        Returns:
            features in channels-last memory.

        The input stays in plain (NCHW) memory: transposing a 2-4 channel map
        costs more than the first conv. The smaller output is made
        channels-last, where the CPU max-pool and convs are several times
        faster. Inputs run through the first conv two channels at a time and
        the results add up (the same function): oneDNN's NCHW kernel is about
        5x slower, forward and backward, for 4 input channels than for 2.
        """
        conv, out = self.first, None
        for start in range(0, len(channels), 2):
            pair = channels[start:start + 2]
            x = torch.empty((pair[0].shape[0], len(pair), *pair[0].shape[-2:]), dtype=torch.float32,
                            device=pair[0].device)
            for j, channel in enumerate(pair):
                x[:, j].copy_(channel)
            weight = conv.weight[:, start:start + len(pair)] * self.input_scale
            part = F.conv2d(x, weight, conv.bias if start == 0 else None, conv.stride, conv.padding)
            out = part if out is None else out + part
        return self.rest(to_channels_last(out))

    def positions(self, features: torch.Tensor) -> torch.Tensor:
        """float [K, C, side, side] (channels-last memory) -> [K, P, C], P = side * side; a view."""
        return features.permute(0, 2, 3, 1).reshape(features.shape[0], self.side * self.side, -1)

    def mix(self, x: torch.Tensor) -> torch.Tensor:
        """float [K, P, C] (from :meth:`positions`) -> float [K, out_features].

        Read as ``[K, C, P]``, the first FC runs along the positions,
        P -> mixed_positions, for every channel; the result, transposed to
        ``[K, mixed_positions, C]``, goes through the second FC along the
        channels. Channels-last memory already holds ``[K, P, C]``, so the
        first FC is ``W_pos @ x`` per sample and the transpose is free: the
        forward pass copies nothing.
        """
        weight, bias = self.mix_positions.weight, self.mix_positions.bias
        x = F.relu(torch.matmul(weight, x) + bias[:, None])                             # [K, Q, C]
        x = F.relu(self.mix_channels(x))                                                # [K, Q, C']
        return x.reshape(x.shape[0], -1)

    def forward(self, channels: list[torch.Tensor]) -> torch.Tensor:
        return self.mix(self.positions(self.conv(channels)))


class LocalEncoder(nn.Module):
    """An agent's own observation -> features: M_o and M_e (each with the trail), O_ph.

    Input: ``grid`` uint8 [M, 3, N, N], ``pheromone`` float32 [M, l, l] or None.
    Output: float32 [M, out_features].
    """

    def __init__(self, size: int, window: int | None, pheromone_scale: float, cfg: NetworkConfig):
        super().__init__()
        args = (cfg.patch, tuple(cfg.conv_channels), cfg.mixed_channels, cfg.mixed_positions)
        self.obstacles = MapEncoder(2, size, *args)
        self.exploration = MapEncoder(2, size, *args)
        self.out_features = 2 * self.obstacles.out_features
        self.pheromone = None
        if window is not None:
            self.pheromone = MapEncoder(1, window, 1, tuple(cfg.pheromone_channels),
                                        cfg.pheromone_channels[1], cfg.pheromone_positions,
                                        input_scale=1.0 / pheromone_scale)
            self.out_features += self.pheromone.out_features

    def forward(self, grid: torch.Tensor, pheromone: torch.Tensor | None) -> torch.Tensor:
        obstacles, exploration, trail = grid.unbind(1)
        parts = [self.obstacles([obstacles, trail]), self.exploration([exploration, trail])]
        if self.pheromone is not None:
            if pheromone is None:
                raise ValueError("this network has a pheromone encoder but the observation has no 'pheromone'; "
                                 "build it for the observation it will see (ActorCritic.for_observation)")
            parts.append(self.pheromone([pheromone]))
        return torch.cat(parts, dim=1)


def _head(in_features: int, hidden: int, out: int, out_gain: float) -> nn.Sequential:
    return nn.Sequential(_init(nn.Linear(in_features, hidden)), nn.ReLU(), _init(nn.Linear(hidden, out), out_gain))


class Actor(nn.Module):
    """pi(a | o): ``grid`` uint8 [M, 3, N, N], ``pheromone`` [M, l, l] or None -> logits float32 [M, 4]."""

    def __init__(self, size: int, window: int | None, pheromone_scale: float, cfg: NetworkConfig):
        super().__init__()
        self.encoder = LocalEncoder(size, window, pheromone_scale, cfg)
        self.head = _head(self.encoder.out_features, cfg.hidden, N_ACTIONS, 0.01)

    def forward(self, grid: torch.Tensor, pheromone: torch.Tensor | None) -> torch.Tensor:
        return self.head(self.encoder(grid, pheromone))


class Critic(nn.Module):
    """V: per-environment inputs -> one value per agent.

    Input: ``grid`` uint8 [E, U, 3, N, N], ``pheromone`` [E, U, l, l] or None,
    ``state`` uint8 [E, 4, N, N] (ignored when critic_input is "local").
    Output: float32 [E, U] (in the value normaliser's units).
    """

    def __init__(self, size: int, window: int | None, pheromone_scale: float, cfg: NetworkConfig):
        super().__init__()
        self.critic_input = cfg.critic_input
        features = 0
        self.state_encoder = self.local_encoder = None
        if cfg.critic_input in ("state", "state+local"):
            self.state_encoder = MapEncoder(4, size, cfg.patch, tuple(cfg.conv_channels), cfg.mixed_channels,
                                            cfg.mixed_positions)
            features += self.state_encoder.out_features
            # Which agent a value is for: a learned vector added to the state
            # features at the agent's own cell of the side x side feature grid.
            self.agent_embedding = nn.Parameter(torch.ones(cfg.conv_channels[1]))
            self.cell_size = -(-size // self.state_encoder.side)
        if cfg.critic_input in ("local", "state+local"):
            self.local_encoder = LocalEncoder(size, window, pheromone_scale, cfg)
            features += self.local_encoder.out_features
        self.head = _head(features, cfg.hidden, 1, 1.0)

    def feature_cell(self, grid: torch.Tensor) -> torch.Tensor:
        """int64 [E*U]: each agent's cell (trail code 255) on the state encoder's feature grid."""
        n = grid.shape[-1]
        trail = grid[:, :, 2].reshape(-1, n * n)
        cell = trail.argmax(dim=1)  # 255, the agent's cell now, is the largest trail code
        rows, cols = cell // n // self.cell_size, cell % n // self.cell_size
        return rows * self.state_encoder.side + cols

    def forward(self, grid: torch.Tensor, pheromone: torch.Tensor | None, state: torch.Tensor | None) -> torch.Tensor:
        e, u = grid.shape[:2]
        parts = []
        if self.state_encoder is not None:
            if state is None:
                raise ValueError(f"critic_input={self.critic_input!r} reads the global state, but state is None")
            encoder = self.state_encoder
            shared = encoder.positions(encoder.conv(list(state.unbind(1))))                 # [E, P, C]
            per_agent = shared.repeat_interleave(u, dim=0)                                  # [E*U, P, C]
            samples = torch.arange(per_agent.shape[0], device=per_agent.device)
            per_agent.index_put_((samples, self.feature_cell(grid)),
                                 self.agent_embedding.expand(per_agent.shape[0], -1), accumulate=True)
            parts.append(encoder.mix(per_agent))
        if self.local_encoder is not None:
            flat_pheromone = None if pheromone is None else pheromone.reshape(e * u, *pheromone.shape[2:])
            parts.append(self.local_encoder(grid.reshape(e * u, *grid.shape[2:]), flat_pheromone))
        return self.head(torch.cat(parts, dim=1)).reshape(e, u)


class ActorCritic(nn.Module):
    """The shared actor and critic, built from an observation's shapes.

    Args:
        grid_shape: ``(3, N, N)``, one agent's grid.
        window: pheromone window side ``l``, or None when the observation has no pheromone.
        pheromone_scale: divides the raw pheromone (P_max, ``world.pheromone_max``).
        cfg: widths and ``critic_input``.
    """

    def __init__(self, grid_shape: tuple[int, int, int], window: int | None, pheromone_scale: float,
                 cfg: NetworkConfig):
        super().__init__()
        cfg.validate()
        size = grid_shape[-1]
        self.cfg = cfg
        self.actor = Actor(size, window, pheromone_scale, cfg)
        self.critic = Critic(size, window, pheromone_scale, cfg)

    @classmethod
    def for_observation(cls, observation: dict[str, torch.Tensor], pheromone_scale: float,
                        cfg: NetworkConfig) -> "ActorCritic":
        """Build for an env observation dict (batched: ``grid`` [B, U, 3, N, N])."""
        pheromone = observation.get("pheromone")
        window = None if pheromone is None else pheromone.shape[-1]
        return cls(tuple(observation["grid"].shape[-3:]), window, pheromone_scale, cfg)

    def logits(self, grid: torch.Tensor, pheromone: torch.Tensor | None) -> torch.Tensor:
        """Actor logits float32 [E, U, 4] for ``grid`` [E, U, 3, N, N], ``pheromone`` [E, U, l, l]."""
        e, u = grid.shape[:2]
        flat_pheromone = None if pheromone is None else pheromone.reshape(e * u, *pheromone.shape[2:])
        return self.actor(grid.reshape(e * u, *grid.shape[2:]), flat_pheromone).reshape(e, u, N_ACTIONS)

    def value(self, grid: torch.Tensor, pheromone: torch.Tensor | None, state: torch.Tensor | None) -> torch.Tensor:
        """Critic values float32 [E, U] (normalised units)."""
        return self.critic(grid, pheromone, state)


def flops_per_sample(model: ActorCritic, observation: dict[str, torch.Tensor]) -> dict[str, float]:
    """Forward FLOPs per agent-sample of the actor and the critic, counted by torch.

    Args:
        observation: a batched observation ([E, U, ...] tensors).
    Returns:
        ``{"actor": ..., "critic": ..., "total": ...}`` in FLOPs (a multiply-add counts 2).
    """
    from torch.utils.flop_counter import FlopCounterMode

    grid, pheromone, state = observation["grid"], observation.get("pheromone"), observation["state"]
    samples = grid.shape[0] * grid.shape[1]
    counts = {}
    with torch.no_grad():
        for name, run in (("actor", lambda: model.logits(grid, pheromone)),
                          ("critic", lambda: model.value(grid, pheromone, state))):
            with FlopCounterMode(display=False) as counter:
                run()
            counts[name] = counter.get_total_flops() / samples
    counts["total"] = counts["actor"] + counts["critic"]
    return counts
