"""Built-in communication strategies: none, range, component, global, lossy.

Each returns the link mask for the engine's map merge (SPEC
"Communication"); the engine counts one message per link and charges the
strategy's ``message_bytes`` for it. The range graph they start from is
the engine's (``Simulator.range_graph``), the one the step kernel uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.contract.api import BuildContext, CommStrategy, Registration
from piloc.contract.hookspecs import hookimpl
from piloc.sim import hashing


def connected_components(adjacency: torch.Tensor) -> torch.Tensor:
    """bool [B, U, U]: i and j (i != j) are in the same connected component.

    Transitive closure by repeated squaring of the boolean adjacency, so
    ``ceil(log2 U)`` batched matrix products, with no per-environment loop.
    """
    u = adjacency.shape[1]
    eye = torch.eye(u, dtype=torch.bool, device=adjacency.device)
    reach = (adjacency | eye).to(torch.float32)
    hops = 1
    while hops < u:
        reach = (torch.bmm(reach, reach) > 0).to(torch.float32)
        hops *= 2
    return (reach > 0) & ~eye


@dataclass
class RangeParams:
    #: Link distance in cells (>= 0); -1 means world.comm_range.
    comm_range: float = -1.0


@dataclass
class NoParams:
    pass


@dataclass
class LossyParams:
    #: Link distance in cells (>= 0); -1 means world.comm_range.
    comm_range: float = -1.0
    #: Probability that a link in range drops this step (both directions together).
    drop_probability: float = 0.2
    #: Extra seed mixed into the drop draws, so sweeps can vary it.
    seed: int = 0


def _range_of(params, context: BuildContext) -> float:
    if params.comm_range < 0 and params.comm_range != -1:
        raise ValueError(f"comm.params.comm_range={params.comm_range} is not allowed; give a distance >= 0 in "
                         "cells, or -1 for world.comm_range")
    value = params.comm_range if params.comm_range >= 0 else context.world.comm_range
    return float(value)


class NoComm(CommStrategy):
    """No messages: every agent keeps its own maps."""

    def links(self, positions, step):
        b, u = positions.shape[:2]
        return torch.zeros((b, u, u), dtype=torch.uint8, device=positions.device)


class RangeComm(CommStrategy):
    """Single hop: each agent merges the pre-exchange maps of the agents within range.

    Declares ``range_links``: the engine builds these links inside its step
    kernel and never calls :meth:`links` in the step loop.
    """

    def __init__(self, comm_range: float, sim):
        self.comm_range = comm_range
        self.range_links = comm_range
        self.sim = sim

    def links(self, positions, step):
        return self.sim.range_graph(self.comm_range).clone()


class ComponentComm(CommStrategy):
    """Every connected group of the range graph shares one merged map."""

    def __init__(self, comm_range: float, sim):
        self.comm_range = comm_range
        self.sim = sim

    def links(self, positions, step):
        return connected_components(self.sim.range_graph(self.comm_range) != 0).to(torch.uint8)


class GlobalComm(CommStrategy):
    """Everyone hears everyone, every step, at any distance."""

    def links(self, positions, step):
        b, u = positions.shape[:2]
        eye = torch.eye(u, dtype=torch.uint8, device=positions.device)
        return (1 - eye).expand(b, u, u).contiguous()


class LossyComm(CommStrategy):
    """Range links that each drop with a fixed probability, drawn from the counter hash.

    The draw for the pair (i, j), i < j, depends on the environment's seed,
    its episode, the step and the pair, so results do not depend on batch
    position or thread count; both directions of a pair drop together.
    """

    def __init__(self, comm_range: float, drop_probability: float, seed: int, sim):
        if not 0.0 <= drop_probability <= 1.0:
            raise ValueError(f"comm.params.drop_probability={drop_probability} must lie in 0..1")
        self.comm_range = comm_range
        self.drop_probability = drop_probability
        self.seed = seed
        self.sim = sim

    def links(self, positions, step):
        b, u = positions.shape[:2]
        linked = self.sim.range_graph(self.comm_range) != 0
        env_seed = self.sim.env_info[:, 1].to(torch.int64) & hashing.MASK32
        episode = self.sim.env_info[:, 2].to(torch.int64)
        first = torch.minimum(torch.arange(u)[:, None], torch.arange(u)[None, :]).to(positions.device)
        second = torch.maximum(torch.arange(u)[:, None], torch.arange(u)[None, :]).to(positions.device)
        pair = hashing.PURPOSE_LINK_DROP << 16 | (first * 256 + second)
        draw = hashing.uniform_tensor(
            env_seed[:, None, None] ^ (self.seed & hashing.MASK32),
            episode[:, None, None],
            step.to(torch.int64)[:, None, None],
            pair[None],
        )
        kept = draw >= self.drop_probability
        return (linked & kept).to(torch.uint8)


@hookimpl
def piloc_comm_strategies():
    return [
        Registration("none", lambda p, c: NoComm(), NoParams, "no communication"),
        Registration("range", lambda p, c: RangeComm(_range_of(p, c), c.sim), RangeParams,
                     "single hop between agents within comm_range (the paper's local communication)"),
        Registration("component", lambda p, c: ComponentComm(_range_of(p, c), c.sim), RangeParams,
                     "each connected group of the range graph merges into one map"),
        Registration("global", lambda p, c: GlobalComm(), NoParams, "all agents share maps every step"),
        Registration("lossy", lambda p, c: LossyComm(_range_of(p, c), p.drop_probability, p.seed, c.sim),
                     LossyParams, "range links that drop with a seeded probability"),
    ]
