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
    #: Show agents the pheromone window (and the critic the field); False is the
    #: paper's "-ph" ablation. The field is still simulated.
    pheromone_observation: bool = True

    @property
    def window(self) -> int:
        """The pheromone window side actually used."""
        return self.pheromone_window or 2 * int(math.floor(self.view_radius)) + 1

    def validate(self) -> "WorldConfig":
        """Raise ``ValueError`` naming the first key outside its allowed range."""
        n = self.map_size
        # key: (kind, lowest, highest, whether the bounds themselves are allowed)
        checks = {
            "n_agents": (int, 1, MAX_AGENTS, True),
            "n_targets": (int, 1, MAX_TARGETS, True),
            "map_size": (int, 4, 1024, True),
            "view_radius": (float, 1.0, float(n), True),
            "comm_range": (float, 0.0, math.inf, True),
            "pheromone_max": (float, 0.0, math.inf, False),
            "pheromone_decay": (float, 0.0, 1.0, None),  # 0 <= lambda < 1
            "pheromone_window": (int, 0, 2 * n + 1, True),
            "time_mark_max": (float, 0.0, math.inf, False),
            "time_mark_rate": (float, 0.0, math.inf, False),
            "max_steps": (int, 1, 32767, True),  # last_seen steps are int16
            "history_length": (int, 3, 64, True),
        }
        if not isinstance(self.pheromone_observation, bool):
            raise ValueError(f"world.pheromone_observation must be true or false, got {self.pheromone_observation!r}")
        for field in fields(self):
            if field.name not in checks:
                continue
            kind, low, high, closed = checks[field.name]
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"world.{field.name} must be a number, got {value!r}")
            if kind is int and int(value) != value:
                raise ValueError(f"world.{field.name} must be an integer, got {value!r}")
            if closed is True:
                inside, allowed = low <= value <= high, f"{low} to {high}"
            elif closed is False:
                inside, allowed = low < value < high, f"greater than {low}"
            else:
                inside, allowed = low <= value < high, f"{low} or more and less than {high}"
            if not inside or value != value:
                raise ValueError(f"world.{field.name}={value!r} is out of range; allowed is {allowed}")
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
