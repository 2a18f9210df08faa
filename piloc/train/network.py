"""The PILOC actor-critic network (paper 4.6), laid out for speed on a few CPU cores.

One actor and one critic, each shared by all agents. Shapes below use the
defaults (:class:`~piloc.train.config.NetworkConfig`) on a 60x60 world, with
``M`` agent-samples and ``E`` environment-samples (``M = E * U``).

The network reads *prepared inputs* (:meth:`ActorCritic.prepare`): the uint8
maps cut once per sample into float32 4x4 patches, the map seen as a 15x15
grid whose channels are the patches' cells ("space to depth"). The trainer
prepares each observation once in the rollout, for the rollout's own
forward pass, and keeps the prepared tensors for every epoch of the update
(``piloc.train.mappo``).

Map encoder (one per input map; the paper's "convolutional module" then
"feature extraction module")::

    uint8 [M, 2, 60, 60]  map + position trail
    -> patch grid float [M, 225, 2*4*4]     (prepare: 4x4 patches, stride 4)
    conv 3x3 pad 1 over the patch grid      -> [M, 32, 15, 15]
       (on the map: a 12x12 conv, stride 4, padding 4)
    max-pool 2x2 (ceil), ReLU               -> [M, 32,  8,  8]
    reshape to positions x channels         -> [M, 64, 32]
    FC along channels (32 -> 32), ReLU      -> [M, 64, 32]
    transpose, FC along positions (64 -> 16), ReLU -> [M, 32, 16] -> flatten 512

``conv_channels`` lists the convs: more entries add 3x3 stride-1 convs (with
ReLUs between) over the patch grid before the pooling.

Pheromone encoder: the same on the 11x11 window (raw pheromone / P_max)
without patches: a 3x3 conv as a matmul on prepared 3x3 patches [M, 121, 9]
-> 16, ReLU, a 3x3 conv -> 16, pool [M, 16, 6, 6] -> FC channels 16 -> FC
positions 36 -> 8 -> 128 features. It is left out when the observation has
no ``pheromone`` key (the "-ph" ablation).

Actor (integration module = channel concatenation, then the output layer)::

    [M_o + trail] 512 ++ [M_e + trail] 512 ++ [O_ph] 128 = 1152
    FC 1152 -> 128, ReLU, FC 128 -> 4 logits (Categorical over left, up, right, down)

Critic, by ``critic_input``:

* ``"state"`` (CTDE, the default): the global state uint8 [E, 4, 60, 60]
  through a map encoder's conv and pool once per *environment* (-> [E, 64, 32]);
  each agent then adds a learned vector at its own cell of the 8x8 grid and
  runs the two FC layers itself, so per-agent rewards get per-agent values
  while the costly conv is shared by the agents of one environment.
  -> 512 features.
* ``"local"`` (IPPO): the agent's own observation through its own encoders
  (separate weights from the actor's) -> 1152 features; ``state`` is never read.
* ``"state+local"``: both, concatenated (1664 features).

then FC -> 128, ReLU, FC 128 -> 1 value per agent.

The paper's feature extraction module: the conv features "are reshaped and
passed through a fully connected (FC) layer, which integrates and transforms
the channel-wise features ..., then transposed ... and further processed by
another FC layer along the new axis". Here the first FC runs along the
channels, the second along the positions.

Why this layout (measured with 2 torch threads on the project's CPU, where a
2048x2048 float32 matmul runs at about 240 GFLOP/s and memory moves at
about 20 GB/s):

* A conv stack at full 60x60 resolution costs about 10x more than this
  whole encoder; reading the map as a 15x15 grid of 4x4 patches does the
  work at 15x15.
* The patches do not overlap, so cutting them is one strided copy, which
  also turns the uint8 codes into floats; the patch grid is then already
  channels-last, the memory format in which oneDNN's conv and max-pool
  are fast. No layout copy is left in the forward pass, and the update
  reads the prepared patches instead of converting the maps in every epoch.
* The first conv reads data, not another layer's output, so its backward
  pass is the weight gradient alone, and the conv runs with 32 input
  channels, where oneDNN comes closest to the matmul rate. An earlier
  layout (a 4x4 stride-4 conv as a matmul, ReLU, then a 3x3 conv) spent a
  third of the update in the thin first layer's memory-bound passes and the
  3x3 conv's input gradient; this one reaches 44-45% of the matmul rate in
  the update against 26-39% (``docs/explanation/performance.md``).
* The pooling, ReLUs and small FC layers are bound by memory and stay a
  small part of the time.

Forward FLOPs per agent-sample (:func:`flops_per_sample`): about 9.6 M for
the actor and 4.5 M for the critic, whose conv is shared by the U agents of
an environment; about 30 MFLOP forward and backward together (260 k
parameters).
``piloc bench train`` measures the rates.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from piloc.train import features as feat
from piloc.train.config import NetworkConfig, PaperModelConfig
from piloc.train.device import module_device, moved

N_ACTIONS = 4

#: Grid channels in the order the prepared ``maps`` patches hold them:
#: obstacle map, position trail, exploration map. The obstacle encoder reads
#: the first two, the exploration encoder the last two, each a contiguous
#: column range of the same tensor.
PATCH_CHANNEL_ORDER = (0, 2, 1)


class _TransposeCopy(torch.autograd.Function):
    """``x.transpose(1, 2).contiguous()`` whose gradient comes back contiguous too.

    With a plain transpose the gradient of the layer before would arrive as a
    strided view, and its ReLU and FC backward passes would each copy it.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        return x.transpose(1, 2).contiguous()

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return grad.transpose(1, 2).contiguous()


def _linear_relu(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``relu(x @ weight.T + bias)`` over the last axis of ``x`` [..., in] -> [..., out].

    The matmul runs on a 2-D view and the ReLU in place on its result: an
    in-place op on the 3-D view ``F.linear`` returns would make autograd copy
    the whole tensor back in the backward pass.
    """
    lead = x.shape[:-1]
    return F.linear(x.reshape(-1, x.shape[-1]), weight, bias).relu_().view(*lead, -1)


def _init(layer: nn.Module, gain: float = math.sqrt(2.0)) -> nn.Module:
    """Orthogonal weights and zero biases (CleanRL's layer_init)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def first_conv_shape(size: int, patch: int) -> tuple[int, int]:
    """(kernel side, output side) of a map encoder's first conv on a ``size`` x ``size`` map.

    ``patch > 1``: a ``patch`` x ``patch`` kernel with the same stride (the
    cells past the last whole patch are not read, as with ``nn.Conv2d``).
    ``patch == 1``: a 3x3 kernel, stride 1, padding 1.
    """
    if patch == 1:
        return 3, size
    if size < patch:
        raise ValueError(f"a {size}x{size} map is smaller than the {patch}x{patch} patch (train.network.patch)")
    return patch, size // patch


def cut_patches(maps: torch.Tensor, patch: int) -> torch.Tensor:
    """The first conv's input patches: ``maps`` [..., C, S, S] -> float32 [..., Q, C * k * k].

    Args:
        maps: uint8 or float maps in raw units (leading dims are kept).
        patch: ``train.network.patch``; see :func:`first_conv_shape` for the
            kernel it stands for.
    Returns:
        ``Q`` = positions of the conv output (row-major), each row the
        ``C x k x k`` values it reads, channel-major: the column order of
        ``nn.Conv2d(...).weight.reshape(out, -1)``.
    """
    *lead, channels, size, _ = maps.shape
    kernel, side = first_conv_shape(size, patch)
    if patch == 1:
        flat = maps.reshape(-1, channels, size, size).float()
        columns = F.unfold(flat, kernel, padding=1)                                     # [K, C*9, S*S]
        return columns.transpose(1, 2).reshape(*lead, side * side, channels * kernel * kernel).contiguous()
    cropped = maps[..., :side * patch, :side * patch]
    blocks = cropped.reshape(*lead, channels, side, patch, side, patch)
    order = list(range(len(lead)))
    c, r, i, q, j = (len(lead) + k for k in range(5))
    # One strided copy cuts the patches and turns the codes into floats.
    out = torch.empty((*lead, side, side, channels, patch, patch), dtype=torch.float32, device=maps.device)
    out.copy_(blocks.permute(*order, r, q, c, i, j))
    return out.reshape(*lead, side * side, channels * patch * patch)


def window_patches(window: torch.Tensor) -> torch.Tensor:
    """3x3 patches (padding 1) of pheromone windows: float [..., l, l] -> float32 [..., l*l, 9]."""
    return cut_patches(window.unsqueeze(-3), 1)


class MapEncoder(nn.Module):
    """3x3 convs over the patch grid, max-pool; FC along channels, FC along positions.

    The first conv of a ``patch`` = k > 1 encoder is a 3x3 conv over the grid
    of k x k patches, whose channels are the patches' cells (the prepared
    input, :func:`cut_patches`): on the map that is one 3k x 3k conv with
    stride k and padding k. Its input needs no gradient, so its backward pass
    is the weight gradient alone. With ``patch == 1`` the first conv is a 3x3
    stride-1 conv on the map itself, run as a matmul on its prepared 3x3
    patches (:func:`window_patches`). Every further conv is 3x3 stride 1.

    Args:
        in_channels: channels of the input map.
        size: side of the (square) input.
        patch: first conv stride (see above).
        channels: output channels of each conv, in order (at least one).
        mixed_channels, mixed_positions: widths of the two FC layers.
        input_scale: multiplies the raw input (1/255 for uint8 maps, 1/P_max
            for pheromone); folded into the first conv's weights.
    """

    def __init__(self, in_channels: int, size: int, patch: int, channels: tuple[int, ...],
                 mixed_channels: int, mixed_positions: int, input_scale: float = 1.0 / 255.0):
        super().__init__()
        self.input_scale = float(input_scale)
        kernel, self.side = first_conv_shape(size, patch)
        self.in_features = in_channels * kernel * kernel
        # patch == 1: weight [c, C*3*3], columns in cut_patches' order.
        self.first = _init(nn.Linear(self.in_features, channels[0])) if patch == 1 else None
        widths = [self.in_features, *channels] if patch > 1 else list(channels)
        self.convs = nn.ModuleList(_init(nn.Conv2d(a, b, kernel_size=3, padding=1))
                                   for a, b in zip(widths[:-1], widths[1:]))
        self.pooled_side = -(-self.side // 2)  # max-pool 2x2, ceil mode
        self.positions = self.pooled_side * self.pooled_side
        self.conv_channels = channels[-1]
        self.mix_channels = _init(nn.Linear(channels[-1], mixed_channels))
        self.mix_positions = _init(nn.Linear(self.positions, mixed_positions))
        self.out_features = mixed_channels * mixed_positions

    def conv(self, patches: torch.Tensor) -> torch.Tensor:
        """The convs and pooling: float [K, Q, in_features] -> float [K, P, C], P = pooled positions.

        Args:
            patches: from :func:`cut_patches`; may be a column slice of a wider
                tensor (rows need not be contiguous).
        """
        k = patches.shape[0]
        reads_raw = self.first is None  # else the first conv is the matmul on 3x3 patches
        if reads_raw:
            x = patches.reshape(k, self.side * self.side, self.in_features)
        else:
            x = _linear_relu(patches, self.first.weight * self.input_scale, self.first.bias)  # [K, Q, c1]
        # [K, side, side, c] viewed as NCHW is channels-last memory: no copy,
        # and the memory format in which oneDNN's convs and max-pool are fast.
        x = x.view(k, self.side, self.side, -1).permute(0, 3, 1, 2)
        for index, layer in enumerate(self.convs):
            if index > 0:
                x = x.relu_()  # between convs
            # The input scale is folded into the weights of the conv that reads raw codes.
            weight = layer.weight * self.input_scale if index == 0 and reads_raw else layer.weight
            x = F.conv2d(x, weight, layer.bias, padding=1)
        x = F.max_pool2d(x, 2, ceil_mode=True).relu_()                                 # [K, C, p, p]
        return x.permute(0, 2, 3, 1).reshape(k, self.positions, -1)

    def mix(self, x: torch.Tensor) -> torch.Tensor:
        """float [K, P, C] (from :meth:`conv`) -> float [K, out_features].

        The first FC mixes the channels at every position (one matmul on the
        channels-last features); the transposed result [K, C', P] goes
        through the second FC along the positions.
        """
        # One copy for the transpose each way: every other op, forward and
        # backward, then reads contiguous memory.
        x = _linear_relu(x, self.mix_channels.weight, self.mix_channels.bias)           # [K, P, C']
        x = _linear_relu(_TransposeCopy.apply(x), self.mix_positions.weight, self.mix_positions.bias)  # [K, C', P']
        return x.reshape(x.shape[0], -1)

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.mix(self.conv(patches))


class LocalEncoder(nn.Module):
    """An agent's own observation -> features: M_o and M_e (each with the trail), O_ph.

    Input: prepared ``maps`` float [M, Q, 3*k*k] and ``pheromone`` float
    [M, l*l, 9] or None (:meth:`ActorCritic.prepare`).
    Output: float32 [M, out_features].
    """

    def __init__(self, size: int, window: int | None, pheromone_scale: float, cfg: PaperModelConfig):
        super().__init__()
        args = (cfg.patch, tuple(cfg.conv_channels), cfg.mixed_channels, cfg.mixed_positions)
        self.obstacles = MapEncoder(2, size, *args)
        self.exploration = MapEncoder(2, size, *args)
        self.channel_width = self.obstacles.in_features // 2
        self.out_features = 2 * self.obstacles.out_features
        self.pheromone = None
        if window is not None:
            self.pheromone = MapEncoder(1, window, 1, tuple(cfg.pheromone_channels),
                                        cfg.pheromone_channels[-1], cfg.pheromone_positions,
                                        input_scale=1.0 / pheromone_scale)
            self.out_features += self.pheromone.out_features

    def forward(self, maps: torch.Tensor, pheromone: torch.Tensor | None) -> torch.Tensor:
        width = self.channel_width
        parts = [self.obstacles(maps[..., :2 * width]), self.exploration(maps[..., width:])]
        if self.pheromone is not None:
            if pheromone is None:
                raise ValueError("this network has a pheromone encoder but the observation has no 'pheromone'; "
                                 "build it for the observation it will see (ActorCritic.for_observation)")
            parts.append(self.pheromone(pheromone))
        return torch.cat(parts, dim=1)


def _head(in_features: int, hidden: int, out: int, out_gain: float) -> nn.Sequential:
    return nn.Sequential(_init(nn.Linear(in_features, hidden)), nn.ReLU(), _init(nn.Linear(hidden, out), out_gain))


def _run_head(head: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """A :func:`_head`, its output layer in float32 even under bfloat16 autocast (PPO compares the
    logits of two passes; bfloat16 rounding would add noise of a few percent to every ratio)."""
    hidden = head[1](head[0](x))
    with torch.autocast(hidden.device.type, enabled=False):
        return head[2](hidden.float())


def _agents_flat(x: torch.Tensor | None) -> torch.Tensor | None:
    """[E, U, ...] -> [E*U, ...] (a view)."""
    return None if x is None else x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])


class Actor(nn.Module):
    """pi(a | o): prepared ``maps`` [M, Q, 3*k*k], ``pheromone`` [M, l*l, 9] or None -> logits float32 [M, 4]."""

    def __init__(self, size: int, window: int | None, pheromone_scale: float, cfg: PaperModelConfig):
        super().__init__()
        self.encoder = LocalEncoder(size, window, pheromone_scale, cfg)
        self.head = _head(self.encoder.out_features, cfg.hidden, N_ACTIONS, 0.01)

    def forward(self, maps: torch.Tensor, pheromone: torch.Tensor | None) -> torch.Tensor:
        return _run_head(self.head, self.encoder(maps, pheromone))


class Critic(nn.Module):
    """V: prepared per-environment inputs -> one value per agent.

    Input (:meth:`ActorCritic.prepare`): ``maps`` [E, U, Q, 3*k*k] and
    ``pheromone`` [E, U, l*l, 9] or None (read when critic_input has
    "local"); ``state`` [E, Q, 4*k*k] and ``cell`` int64 [E, U] (read when
    it has "state").
    Output: float32 [E, U] (in the value normaliser's units).
    """

    def __init__(self, size: int, window: int | None, pheromone_scale: float, network: NetworkConfig):
        super().__init__()
        cfg = network.paper
        self.critic_input = network.critic_input
        features = 0
        self.state_encoder = self.local_encoder = None
        self.scalars = 2 if (network.critic_scalars and self.reads_state) else 0
        if self.reads_state:
            self.state_encoder = MapEncoder(4, size, cfg.patch, tuple(cfg.conv_channels), cfg.mixed_channels,
                                            cfg.mixed_positions)
            features += self.state_encoder.out_features
            # Which agent a value is for: a learned vector added to the state
            # features at the agent's own cell of the pooled feature grid.
            self.agent_embedding = nn.Parameter(torch.ones(cfg.conv_channels[-1]))
            self.cell_size = -(-size // self.state_encoder.pooled_side)
        if network.critic_input in ("local", "state+local"):
            self.local_encoder = LocalEncoder(size, window, pheromone_scale, cfg)
            features += self.local_encoder.out_features
        self.head = _head(features + self.scalars, cfg.hidden, 1, 1.0)

    @property
    def reads_state(self) -> bool:
        return self.critic_input in ("state", "state+local")

    def feature_cell(self, grid: torch.Tensor) -> torch.Tensor:
        """int64 [E, U]: each agent's cell (trail code 255) on the state encoder's pooled grid.

        Args:
            grid: uint8 [E, U, 3, N, N] observation grids.
        """
        e, u, _, n, _ = grid.shape
        trail = grid[:, :, 2].reshape(e, u, n * n)
        cell = trail.argmax(dim=2)  # 255, the agent's cell now, is the largest trail code
        rows, cols = cell // n // self.cell_size, cell % n // self.cell_size
        return rows * self.state_encoder.pooled_side + cols

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        maps = inputs.get("maps")
        e, u = inputs["cell"].shape if self.reads_state else maps.shape[:2]
        parts = []
        if self.state_encoder is not None:
            state = inputs.get("state")
            if state is None:
                raise ValueError(f"critic_input={self.critic_input!r} reads the global state, but state is None")
            encoder = self.state_encoder
            shared = encoder.conv(state)                                                # [E, P, C]
            per_agent = shared.repeat_interleave(u, dim=0)                              # [E*U, P, C]
            samples = torch.arange(per_agent.shape[0], device=per_agent.device)
            # Out of place: the in-place form on repeat_interleave's result (a
            # view) would make autograd copy the whole tensor back.
            per_agent = per_agent.index_put((samples, inputs["cell"].reshape(-1)),
                                            self.agent_embedding.to(per_agent.dtype).expand(per_agent.shape[0], -1),
                                            accumulate=True)
            parts.append(encoder.mix(per_agent))
        if self.local_encoder is not None:
            parts.append(self.local_encoder(_agents_flat(maps), _agents_flat(inputs.get("pheromone"))))
        if self.scalars:
            scalars = inputs.get("scalars")
            if scalars is None:
                raise ValueError("critic_scalars is on: give prepare() the scalars (critic_scalars())")
            parts.append(scalars[:, None, :].expand(e, u, self.scalars).reshape(e * u, self.scalars).to(parts[0].dtype))
        return _run_head(self.head, torch.cat(parts, dim=1)).reshape(e, u)


class ActorCritic(nn.Module):
    """The shared actor and critic, built from an observation's shapes.

    Args:
        grid_shape: ``(3, N, N)``, one agent's grid.
        window: pheromone window side ``l``, or None when the observation has no pheromone.
        pheromone_scale: divides the raw pheromone (P_max, ``world.pheromone_max``).
        cfg: widths and ``critic_input``.

    Two ways in: :meth:`logits` and :meth:`value` take env observations;
    :meth:`prepare` cuts an observation's patches once, and
    :meth:`logits_of` and :meth:`value_of` read them (the trainer's way:
    each sample is prepared once and read by every epoch).
    """

    def __init__(self, grid_shape: tuple[int, int, int], window: int | None, pheromone_scale: float,
                 cfg: NetworkConfig):
        super().__init__()
        cfg.validate()
        size = grid_shape[-1]
        self.cfg = cfg
        #: The pheromone window side l, or None without a pheromone observation (as the egocentric model has it).
        self.window = window
        self.actor = Actor(size, window, pheromone_scale, cfg.paper)
        self.critic = Critic(size, window, pheromone_scale, cfg)

    @classmethod
    def for_observation(cls, observation: dict[str, torch.Tensor], pheromone_scale: float,
                        cfg: NetworkConfig) -> "ActorCritic":
        """Build for an env observation dict (batched: ``grid`` [B, U, 3, N, N])."""
        pheromone = observation.get("pheromone")
        window = None if pheromone is None else pheromone.shape[-1]
        return cls(tuple(observation["grid"].shape[-3:]), window, pheromone_scale, cfg)

    def prepare(self, grid: torch.Tensor, pheromone: torch.Tensor | None = None,
                state: torch.Tensor | None = None, scalars: torch.Tensor | None = None,
                goal_hint: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The network's inputs for an observation, each sample's patches cut once.

        Args:
            grid: uint8 [E, U, 3, N, N]; pheromone: float32 [E, U, l, l] or None;
            state: uint8 [E, 4, N, N], or None to prepare only what the actor
                (and a "local" critic) reads;
            scalars: float32 [E, 2] (:func:`piloc.train.egocentric.critic_scalars`),
                read with a state when ``critic_scalars`` is on.
            goal_hint: the observation's Frontier goal hint, if it has one; the
                paper's network reads no hint, so it is ignored.
        Returns:
            ``maps`` float32 [E, U, Q, 3*k*k] (channels in
            :data:`PATCH_CHANNEL_ORDER`), ``pheromone`` float32 [E, U, l*l, 9]
            when given; with a state and a critic that reads it, ``state``
            float32 [E, Q, 4*k*k] and ``cell`` int64 [E, U] (and ``scalars``);
            ``mask`` bool [E, U, 4], the moves the agent's own map allows.
            Every tensor has the environment-sample axis first, so a batch of
            them can be stored and indexed together.
        """
        patch = self.cfg.paper.patch
        inputs = {"maps": cut_patches(grid[:, :, PATCH_CHANNEL_ORDER], patch)}
        rows, cols = feat.agent_cells(grid[:, :, 2])
        inputs["mask"] = feat.action_mask(grid[:, :, 0], rows, cols)
        if pheromone is not None:
            inputs["pheromone"] = window_patches(pheromone)
        if state is not None and self.critic.reads_state:
            inputs["state"] = cut_patches(state, patch)
            inputs["cell"] = self.critic.feature_cell(grid)
            if self.critic.scalars:
                if scalars is None:
                    raise ValueError("critic_scalars is on: give prepare() the scalars (critic_scalars())")
                inputs["scalars"] = scalars.to(torch.float32)
        return inputs

    def logits_of(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Actor logits float32 [E, U, 4] from :meth:`prepare`'s inputs."""
        maps = inputs["maps"]
        e, u = maps.shape[:2]
        logits = self.actor(_agents_flat(maps), _agents_flat(inputs.get("pheromone"))).reshape(e, u, N_ACTIONS)
        return feat.apply_mask(logits, inputs["mask"]) if self.cfg.action_mask else logits.float()

    def value_of(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Critic values float32 [E, U] (normalised units) from :meth:`prepare`'s inputs."""
        return self.critic(inputs)

    def logits(self, grid: torch.Tensor, pheromone: torch.Tensor | None,
               goal_hint: torch.Tensor | None = None) -> torch.Tensor:
        """Actor logits float32 [E, U, 4] for ``grid`` [E, U, 3, N, N], ``pheromone`` [E, U, l, l].

        The inputs are prepared on the observation's device and computed on the
        model's; ``goal_hint`` is ignored (see :meth:`prepare`).
        """
        return self.logits_of(moved(self.prepare(grid, pheromone), module_device(self)))

    def value(self, grid: torch.Tensor, pheromone: torch.Tensor | None, state: torch.Tensor | None,
              scalars: torch.Tensor | None = None) -> torch.Tensor:
        """Critic values float32 [E, U] (normalised units) for an observation."""
        return self.value_of(moved(self.prepare(grid, pheromone, state, scalars), module_device(self)))


def flops_per_sample(model: ActorCritic, observation: dict[str, torch.Tensor]) -> dict[str, float]:
    """Forward FLOPs per agent-sample of the actor and the critic, counted by torch.

    Args:
        observation: a batched observation ([E, U, ...] tensors).
    Returns:
        ``{"actor": ..., "critic": ..., "total": ...}`` in FLOPs (a multiply-add counts 2).
    """
    from torch.utils.flop_counter import FlopCounterMode

    grid = observation["grid"]
    inputs = model.prepare(grid, observation.get("pheromone"), observation.get("state"))
    samples = grid.shape[0] * grid.shape[1]
    counts = {}
    with torch.no_grad():
        for name, run in (("actor", lambda: model.logits_of(inputs)), ("critic", lambda: model.value_of(inputs))):
            with FlopCounterMode(display=False) as counter:
                run()
            counts[name] = counter.get_total_flops() / samples
    counts["total"] = counts["actor"] + counts["critic"]
    return counts
