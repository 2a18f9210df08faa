"""Push gossip: every agent sends its maps to one random peer within range each step."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.contract.api import CommStrategy, Registration
from piloc.contract.hookspecs import hookimpl
from piloc.sim import hashing

# A purpose of the range piloc sets aside for plugins, so our draws never coincide with piloc's.
PURPOSE_GOSSIP = hashing.plugin_purpose(0x6051)


@dataclass
class GossipParams:
    #: Link distance in cells; a negative value means world.comm_range.
    comm_range: float = -1.0


class GossipComm(CommStrategy):
    """Each agent j pushes to one uniformly drawn agent i within range: ``links[b, i, j] = 1``."""

    def __init__(self, comm_range: float, sim):
        self.comm_range = comm_range
        self.sim = sim

    def links(self, positions: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        b, u = positions.shape[:2]
        in_range = self.sim.range_graph(self.comm_range) != 0  # bool [B, U, U], the engine's range graph
        # One draw per sender j, uniform over its in-range receivers.
        seed = self.sim.env_info[:, 1].to(torch.int64) & hashing.MASK32
        episode = self.sim.env_info[:, 2].to(torch.int64)
        senders = torch.arange(u, device=positions.device)
        draw = hashing.hash4_tensor(seed[:, None], episode[:, None], step.to(torch.int64)[:, None],
                                    (PURPOSE_GOSSIP << 16) | senders[None, :])  # [B, U]
        receivers_per_sender = in_range.sum(dim=1)  # [B, U]: column j counts i's in range of j
        choice = torch.where(receivers_per_sender > 0, draw % receivers_per_sender.clamp(min=1), -1)
        # Rank of each receiver i among sender j's receivers, in index order.
        rank = torch.cumsum(in_range.to(torch.int64), dim=1) - 1  # [B, i, j]
        chosen = in_range & (rank == choice[:, None, :])
        return chosen.to(torch.uint8)


@hookimpl
def piloc_comm_strategies():
    def build(params: GossipParams, context):
        comm_range = params.comm_range if params.comm_range >= 0 else context.world.comm_range
        return GossipComm(float(comm_range), context.sim)

    return [Registration("gossip", build, GossipParams, "push gossip: one random peer in range per agent per step")]
