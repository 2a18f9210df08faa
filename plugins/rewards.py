"""Built-in reward terms (SPEC "Rewards", paper eq. 6-9).

Each is one of the engine's fused kinds (``piloc.sim.reward``): the term
declares its kind and parameters, and the simulator's step kernel computes
it, multiplied by its config weight; the formulas live there and in the
numpy reference, nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

from piloc.contract.api import FusedTerm, Registration, RewardTerm
from piloc.contract.hookspecs import hookimpl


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
    """r_e = per_cell * n_e, computed by the engine."""

    def __init__(self, params: ExplorationParams):
        self.fused = FusedTerm("exploration", (params.per_cell,))


class Reexploration(RewardTerm):
    """r_re = scale * sum (1 + v_m / mark_max) + offset, or found_value on finding a target; computed by the engine."""

    def __init__(self, params: ReexplorationParams):
        self.fused = FusedTerm("reexploration", (params.scale, params.offset, params.found_value))


class Collision(RewardTerm):
    """r_co = -penalty per blocked move, computed by the engine."""

    def __init__(self, params: CollisionParams):
        self.fused = FusedTerm("collision", (params.penalty,))


class Pheromone(RewardTerm):
    """r_ph = alpha * (I' - I) / I' + beta * (I' - I), computed by the engine."""

    def __init__(self, params: PheromoneParams):
        self.fused = FusedTerm("pheromone", (params.alpha, params.beta))


class TargetFound(RewardTerm):
    """bonus per target the agent found this step, computed by the engine."""

    def __init__(self, params: TargetFoundParams):
        self.fused = FusedTerm("target_found", (params.bonus,))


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
