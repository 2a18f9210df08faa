"""The world's settings, with the ranges each one allows."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from piloc.validation import ConfigError, allowed, check_fields

# Kernels unroll loops over agents, so the count has a compile-time ceiling.
MAX_AGENTS = 16
MAX_TARGETS = 1024


@dataclass
class WorldConfig:
    """Settings of one batch of PILOC worlds (SPEC defaults).

    Every field is a config key; ``validate()`` names the key and the allowed
    range of anything out of bounds (the rule beside each field).
    """

    #: Agents per environment (U).
    n_agents: int = field(default=2, metadata=allowed(1, MAX_AGENTS))
    #: Moving targets per environment (G).
    n_targets: int = field(default=6, metadata=allowed(1, MAX_TARGETS))
    #: Side of the square grid (N); every map in the pool must have it.
    map_size: int = field(default=60, metadata=allowed(4, 1024))
    #: Sensing radius v, in cells (Euclidean); at most map_size.
    view_radius: float = 5.0
    #: Communication range c, in cells (Euclidean).
    comm_range: float = field(default=10.0, metadata=allowed(0.0, math.inf))
    #: Pheromone ceiling P_max.
    pheromone_max: float = field(default=10.0, metadata=allowed(0.0, low_open=True))
    #: Pheromone evaporation rate lambda: every cell is multiplied by 1 - lambda per step.
    pheromone_decay: float = field(default=0.02, metadata=allowed(0.0, 1.0, high_open=True))
    #: Side l of the pheromone window (odd); 0 means 2 * floor(v) + 1.
    pheromone_window: int = field(default=0, metadata=allowed(0))
    #: Largest time mark (a cell unseen this long or longer shows this mark).
    time_mark_max: float = field(default=0.3, metadata=allowed(0.0, low_open=True))
    #: Time mark growth per step since a cell was last seen.
    time_mark_rate: float = field(default=0.3 / 250, metadata=allowed(0.0, low_open=True))
    #: Episode step limit; an episode reaching it is truncated (last_seen steps are int16).
    max_steps: int = field(default=250, metadata=allowed(1, 32767))
    #: Positions remembered per agent (the hybrid fallback reads the last 10).
    history_length: int = field(default=10, metadata=allowed(3, 64))
    #: Show agents the pheromone window (and the critic the field); False is the
    #: paper's "-ph" ablation. The field is still simulated.
    pheromone_observation: bool = True

    @property
    def window(self) -> int:
        """The pheromone window side actually used."""
        return self.pheromone_window or 2 * int(math.floor(self.view_radius)) + 1

    #: Where the simulator runs: "cpu" (default), "cuda" (an NVIDIA GPU; the env's
    #: tensors then live on torch's "cuda" device) or "vulkan". Results do not depend
    #: on it; it may change when a run is resumed.
    backend: str = field(default="cpu", metadata=allowed(choices=("cpu", "cuda", "vulkan")))

    def validate(self) -> "WorldConfig":
        """Raise :class:`~piloc.validation.ConfigError` naming the first key outside its allowed range."""
        check_fields(self, "world")
        n = self.map_size
        if not 1.0 <= self.view_radius <= n:  # also NaN
            raise ConfigError(f"world.view_radius={self.view_radius!r} is out of range; allowed is 1.0 to {float(n)} "
                              "(the map size)")
        if self.pheromone_window > 2 * n + 1:
            raise ConfigError(f"world.pheromone_window={self.pheromone_window} is out of range; allowed is "
                              f"0 to {2 * n + 1}")
        if self.time_mark_max / self.time_mark_rate > 2**20:
            raise ConfigError(
                f"world.time_mark_rate={self.time_mark_rate!r} is too small for time_mark_max="
                f"{self.time_mark_max!r}: marks would take over 2**20 steps to saturate; "
                f"allowed is time_mark_rate >= {self.time_mark_max / 2**20:.3g}"
            )
        if self.pheromone_window and self.pheromone_window % 2 == 0:
            raise ConfigError(
                f"world.pheromone_window={self.pheromone_window} must be odd so the "
                "window centres on the agent (or 0 for 2 * floor(view_radius) + 1)"
            )
        return self
