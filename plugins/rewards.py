"""Built-in reward terms (SPEC "Rewards", paper eq. 6-9).

Each term maps the step's per-agent quantities to float32 [B, U]; the
environment multiplies it by its config weight and sums the terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.hookspecs import hookimpl
from piloc.plugin_api import Registration, RewardTerm


@dataclass
class ExplorationParams:
    #: Reward per passable cell the agent revealed this step (r_e = 0.5 n_e).
    per_cell: float = 0.5


@dataclass
class ReexplorationParams:
    #: r_re = scale * sum over passable cells in view of (1 + v_m / mark_max) + offset ...
    scale: float = 0.01
    offset: float = -1.0
    #: ... or this value when the agent found a target this step.
    found_value: float = 0.1


@dataclass
class CollisionParams:
    #: Subtracted for each blocked move (the paper's r_co = 3).
    penalty: float = 3.0


@dataclass
class PheromoneParams:
    #: r_ph = alpha * (I' - I) / I' + beta * (I' - I); the first term is 0 when I' = 0.
    alpha: float = 0.1
    beta: float = 0.1


@dataclass
class TargetFoundParams:
    #: Reward per target the agent found this step. The paper has no such term
    #: beyond r_re's found_value, so the default 0 keeps its reward unchanged.
    bonus: float = 0.0


class Exploration(RewardTerm):
    def __init__(self, params: ExplorationParams):
        self.per_cell = params.per_cell

    def __call__(self, quantities):
        return self.per_cell * quantities["newly_revealed"].to(torch.float32)


class Reexploration(RewardTerm):
    def __init__(self, params: ReexplorationParams):
        self.params = params

    def __call__(self, quantities):
        p = self.params
        searching = p.scale * quantities["reexplore_sum"] + p.offset
        found = quantities["found_by_agent"] > 0
        return torch.where(found, torch.full_like(searching, p.found_value), searching)


class Collision(RewardTerm):
    def __init__(self, params: CollisionParams):
        self.penalty = params.penalty

    def __call__(self, quantities):
        return -self.penalty * quantities["collided"].to(torch.float32)


class Pheromone(RewardTerm):
    def __init__(self, params: PheromoneParams):
        self.params = params

    def __call__(self, quantities):
        before, now = quantities["pheromone_sum_before"], quantities["pheromone_sum"]
        change = before - now
        relative = torch.where(before > 0, change / torch.where(before > 0, before, 1.0), 0.0)
        return self.params.alpha * relative + self.params.beta * change


class TargetFound(RewardTerm):
    def __init__(self, params: TargetFoundParams):
        self.bonus = params.bonus

    def __call__(self, quantities):
        return self.bonus * quantities["found_by_agent"].to(torch.float32)


@hookimpl
def piloc_reward_terms():
    return [
        Registration("exploration", lambda p, c: Exploration(p), ExplorationParams,
                     "r_e: per passable cell newly revealed by the agent's own sensing"),
        Registration("reexploration", lambda p, c: Reexploration(p), ReexplorationParams,
                     "r_re: revisiting stale cells, or found_value on finding a target"),
        Registration("collision", lambda p, c: Collision(p), CollisionParams, "r_co: per blocked move"),
        Registration("pheromone", lambda p, c: Pheromone(p), PheromoneParams,
                     "r_ph: moving towards less pheromone (inverse guidance)"),
        Registration("target_found", lambda p, c: TargetFound(p), TargetFoundParams,
                     "bonus per target found (0 by default, as in the paper)"),
    ]
