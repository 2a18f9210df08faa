"""The ``crowding`` reward term: a penalty for every teammate close by."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.hookspecs import hookimpl
from piloc.plugin_api import Registration, RewardTerm


@dataclass
class CrowdingParams:
    #: Distance in cells within which a teammate counts as crowding.
    radius: float = 3.0
    #: Lost per step for each teammate that close.
    penalty: float = 0.1


class Crowding(RewardTerm):
    """``-penalty`` per teammate within ``radius`` cells, after this step's moves."""

    def __init__(self, params: CrowdingParams, sim):
        self.radius_sq = params.radius**2
        self.penalty = params.penalty
        self.sim = sim  # read only: the live simulator state

    def __call__(self, quantities: dict[str, torch.Tensor]) -> torch.Tensor:
        positions = self.sim.positions  # int32 [B, U, 2]
        delta = (positions[:, :, None] - positions[:, None]).to(torch.float32)
        close = (delta * delta).sum(-1) <= self.radius_sq  # bool [B, U, U], the diagonal is True
        teammates = close.sum(dim=2) - 1  # [B, U], not counting yourself
        return -self.penalty * teammates.to(torch.float32)  # float32 [B, U]


@hookimpl
def piloc_reward_terms():
    return [Registration("crowding", lambda params, context: Crowding(params, context.sim), CrowdingParams,
                         "a penalty per teammate within a radius")]
