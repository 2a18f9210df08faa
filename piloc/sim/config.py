"""The world's settings, with the ranges each one allows."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

# Kernels unroll loops over agents, so the count has a compile-time ceiling.
MAX_AGENTS = 16
MAX_TARGETS = 1024


@dataclass
class WorldConfig:
    """Settings of one batch of PILOC worlds (SPEC defaults).

    Every field is a config key; ``validate()`` names the key and the allowed
    range of anything out of bounds.
    """

    #: Agents per environment (U).
    n_agents: int = 2
    #: Moving targets per environment (G).
    n_targets: int = 6
    #: Side of the square grid (N); every map in the pool must have it.
    map_size: int = 60
    #: Sensing radius v, in cells (Euclidean).
    view_radius: float = 5.0
    #: Communication range c, in cells (Euclidean).
    comm_range: float = 10.0
    #: Pheromone ceiling P_max.
    pheromone_max: float = 10.0
    #: Pheromone evaporation rate lambda: every cell is multiplied by 1 - lambda per step.
    pheromone_decay: float = 0.02
    #: Side l of the pheromone window; 0 means 2 * floor(v) + 1.
    pheromone_window: int = 0
    #: Largest time mark (a cell unseen this long or longer shows this mark).
    time_mark_max: float = 0.3
    #: Time mark growth per step since a cell was last seen.
    time_mark_rate: float = 0.3 / 250
    #: Episode step limit; an episode reaching it is truncated.
    max_steps: int = 250
    #: Positions remembered per agent (the hybrid fallback reads the last 10).
    history_length: int = 10

    @property
    def window(self) -> int:
        """The pheromone window side actually used."""
        return self.pheromone_window or 2 * int(math.floor(self.view_radius)) + 1

    def validate(self) -> "WorldConfig":
        """Raise ``ValueError`` naming the first key outside its allowed range."""
        checks = {
            "n_agents": (1, MAX_AGENTS, int),
            "n_targets": (1, MAX_TARGETS, int),
            "map_size": (4, 1024, int),
            "view_radius": (1.0, float(self.map_size), float),
            "comm_range": (0.0, math.inf, float),
            "pheromone_max": (1e-6, math.inf, float),
            "pheromone_decay": (0.0, 0.999999, float),
            "pheromone_window": (0, 2 * self.map_size + 1, int),
            "time_mark_max": (1e-6, math.inf, float),
            "time_mark_rate": (1e-9, math.inf, float),
            "max_steps": (1, 2**30, int),
            "history_length": (3, 64, int),
        }
        for field in fields(self):
            low, high, kind = checks[field.name]
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"world.{field.name} must be a number, got {value!r}")
            if kind is int and int(value) != value:
                raise ValueError(f"world.{field.name} must be an integer, got {value!r}")
            if not (low <= value <= high) or (isinstance(value, float) and math.isnan(value)):
                raise ValueError(
                    f"world.{field.name}={value!r} is out of range; allowed is {low} to {high}"
                )
        if self.time_mark_max / self.time_mark_rate > 2**20:
            raise ValueError(
                f"world.time_mark_rate={self.time_mark_rate!r} is too small for time_mark_max="
                f"{self.time_mark_max!r}: marks would take over 2**20 steps to saturate; "
                f"allowed is time_mark_rate >= {self.time_mark_max / 2**20:.3g}"
            )
        if self.pheromone_window and self.pheromone_window % 2 == 0:
            raise ValueError(
                f"world.pheromone_window={self.pheromone_window} must be odd so the "
                "window centres on the agent (or 0 for 2 * floor(view_radius) + 1)"
            )
        return self
