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
    reshape to positions x channels         -> [M, 64, 32]
    FC along channels (32 -> 32), ReLU      -> [M, 64, 32]
    transpose, FC along positions (64 -> 16), ReLU -> [M, 32, 16] -> flatten 512

Pheromone encoder: the same with a 3x3 stride-1 first conv on the 11x11
window (raw pheromone / P_max): [M, 1, 11, 11] -> conv 16 -> pool -> [M, 16, 6, 6]
-> conv 16 -> FC channels 16 -> FC positions 36 -> 8 -> 128 features. It is
left out when the observation has no ``pheromone`` key (the "-ph" ablation).

Actor (integration module = channel concatenation, then the output layer)::

    [M_o + trail] 512 ++ [M_e + trail] 512 ++ [O_ph] 128 = 1152
    FC 1152 -> 128, ReLU, FC 128 -> 4 logits (Categorical over left, up, right, down)

Critic, by ``critic_input``:

* ``"state"`` (CTDE, the default): the global state uint8 [E, 4, 60, 60]
  through a map encoder's conv layers once per *environment*
  (-> [E, 32, 8, 8]); each agent then appends its own cell marker (its trail
  channel max-pooled to 8x8) as a 33rd channel and runs the two FC layers
  itself, so per-agent rewards get per-agent values while the costly convs
  are shared by the agents of one environment. -> 512 features.
* ``"local"`` (IPPO): the agent's own observation through its own encoders
  (separate weights from the actor's) -> 1152 features; ``state`` is never read.
* ``"state+local"``: both, concatenated (1664 features).

then FC -> 128, ReLU, FC 128 -> 1 value per agent.

Why this layout: on two CPU cores a conv at full 60x60 resolution costs
~10x more than the whole encoder above; the 4x4 patchify conv is a single
matrix multiply, and everything runs in channels-last memory format, which
oneDNN's CPU kernels handle 1.5-2.6x faster. Forward FLOPs per agent-sample
are reported by :func:`flops_per_sample` (about 3.5 MFLOP for actor + critic).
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


def scaled_float(x: torch.Tensor, scale: float) -> torch.Tensor:
    """``x * scale`` as float32 in channels-last memory, converted in one copy (x: [K, C, H, W])."""
    out = torch.empty(x.shape, dtype=torch.float32, device=x.device, memory_format=torch.channels_last)
    return out.copy_(x).mul_(scale)


class MapEncoder(nn.Module):
    """Convs and pooling, then an FC along channels and an FC along positions.

    Args:
        in_channels: channels of the input map.
        size: side of the (square) input.
        patch: first conv kernel and stride; 1 means a 3x3 stride-1 conv.
        channels: output channels of the two convs.
        mixed_channels, mixed_positions: widths of the two FC layers.
        extra_channels: channels appended to the conv features by the caller
            before the FC layers (the critic's agent marker).
    """

    def __init__(self, in_channels: int, size: int, patch: int, channels: tuple[int, int],
                 mixed_channels: int, mixed_positions: int, extra_channels: int = 0):
        super().__init__()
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
        # ReLU after the pooling: max-pool and ReLU commute, and the ReLU then
        # touches a quarter of the values.
        self.convs = nn.Sequential(
            _init(first), nn.MaxPool2d(2, ceil_mode=True), nn.ReLU(inplace=True),
            _init(nn.Conv2d(c1, c2, kernel_size=3, padding=1)), nn.ReLU(inplace=True),
        )
        self.side = side
        self.conv_channels = c2
        self.mix_channels = _init(nn.Linear(c2 + extra_channels, mixed_channels))
        self.mix_positions = _init(nn.Linear(side * side, mixed_positions))
        self.out_features = mixed_channels * mixed_positions

    def conv(self, x: torch.Tensor) -> torch.Tensor:
        """float [K, C_in, S, S] -> float [K, c2, side, side] (channels-last)."""
        return self.convs(to_channels_last(x))

    def mix(self, features: torch.Tensor) -> torch.Tensor:
        """float [K, C, side, side] -> float [K, out_features]."""
        k = features.shape[0]
        # Channels-last memory is already positions x channels: the permute is free.
        x = features.permute(0, 2, 3, 1).reshape(k, self.side * self.side, -1)
        x = F.relu(self.mix_channels(x))                     # [K, P, mixed_channels]
        x = F.relu(self.mix_positions(x.transpose(1, 2)))    # [K, mixed_channels, mixed_positions]
        return x.reshape(k, -1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mix(self.conv(x))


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
                                        cfg.pheromone_channels[1], cfg.pheromone_positions)
            self.out_features += self.pheromone.out_features
        self.pheromone_scale = float(pheromone_scale)

    def forward(self, grid: torch.Tensor, pheromone: torch.Tensor | None) -> torch.Tensor:
        parts = [self.obstacles(scaled_float(grid[:, (0, 2)], 1.0 / 255.0)),
                 self.exploration(scaled_float(grid[:, (1, 2)], 1.0 / 255.0))]
        if self.pheromone is not None:
            if pheromone is None:
                raise ValueError("this network was built with a pheromone encoder but the observation has no 'pheromone'")
            parts.append(self.pheromone(scaled_float(pheromone.unsqueeze(1), 1.0 / self.pheromone_scale)))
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
                                            cfg.mixed_positions, extra_channels=1)
            features += self.state_encoder.out_features
            side = self.state_encoder.side
            kernel = -(-size // side)
            # The agent marker pools the trail to the conv features' grid; a plain
            # max-pool does when its windows tile the map into exactly side x side.
            self.marker_kernel = kernel if -(-size // kernel) == side else 0
        if cfg.critic_input in ("local", "state+local"):
            self.local_encoder = LocalEncoder(size, window, pheromone_scale, cfg)
            features += self.local_encoder.out_features
        self.head = _head(features, cfg.hidden, 1, 1.0)

    def forward(self, grid: torch.Tensor, pheromone: torch.Tensor | None, state: torch.Tensor | None) -> torch.Tensor:
        e, u = grid.shape[:2]
        parts = []
        if self.state_encoder is not None:
            shared = self.state_encoder.conv(scaled_float(state, 1.0 / 255.0))      # [E, C, h, w]
            side = self.state_encoder.side
            trail = grid[:, :, 2].reshape(e * u, 1, *grid.shape[-2:])
            if self.marker_kernel:
                # Pool the bytes: max commutes with scaling, and uint8 moves 4x less memory.
                pooled = F.max_pool2d(trail, self.marker_kernel, self.marker_kernel, ceil_mode=True)
            else:
                pooled = F.adaptive_max_pool2d(trail.float(), side)
            marker = scaled_float(pooled, 1.0 / 255.0)                                  # [E*U, 1, h, w]
            per_agent = torch.cat([shared.repeat_interleave(u, dim=0), to_channels_last(marker)], dim=1)
            parts.append(self.state_encoder.mix(to_channels_last(per_agent)))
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
