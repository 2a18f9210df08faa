"""Periodic communication: agents in range exchange maps only every ``period`` steps."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.hookspecs import hookimpl
from piloc.plugin_api import CommStrategy, Registration


@dataclass
class PeriodicParams:
    #: Steps between two exchanges; 1 behaves like the built-in `range`.
    period: int = 5
    #: Link distance in cells; a negative value means world.comm_range.
    comm_range: float = -1.0


class PeriodicComm(CommStrategy):
    """Agents within ``comm_range`` exchange maps at reset and on every ``period``-th step."""

    def __init__(self, period: int, comm_range: float, sim):
        self.period = period
        self.comm_range = comm_range
        self.sim = sim  # read only: the live simulator state

    def links(self, positions: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        in_range = self.sim.range_graph(self.comm_range)  # uint8 [B, U, U], no self-links
        now = (step % self.period == 0).to(torch.uint8)  # uint8 [B]: is this an exchange step?
        return in_range * now[:, None, None]


@hookimpl
def piloc_comm_strategies():
    def build(params: PeriodicParams, context):
        if params.period < 1:
            # A ValueError from a builder is reported as a config error naming the plugin.
            raise ValueError(f"period={params.period} must be at least 1")
        comm_range = params.comm_range if params.comm_range >= 0 else context.world.comm_range
        return PeriodicComm(params.period, float(comm_range), context.sim)

    return [Registration("periodic", build, PeriodicParams, "range links, but only every `period` steps")]
