"""Built-in fallback planners: ``none`` and ``hybrid`` (SPEC "Hybrid decision mechanism")."""

from __future__ import annotations

from dataclasses import dataclass

from piloc.hookspecs import hookimpl
from piloc.plugin_api import Registration


@dataclass
class NoParams:
    pass


@dataclass
class HybridParams:
    #: Positions looked back over to decide that an agent is stuck.
    window: int = 10
    #: Stuck when the current cell occurs more than this many times in the window.
    max_repeats: int = 3
    #: When a plan ends: "seen" (SPEC: once its target was in view again) or
    #: "explored" (once a frontier target no longer borders unknown cells).
    goal_done: str = "seen"


def _build_hybrid(params: HybridParams, context):
    from piloc.planning import HybridPlanner

    if params.goal_done not in ("seen", "explored"):
        raise ValueError(f"fallback.params.goal_done={params.goal_done!r}; allowed: seen, explored")
    return HybridPlanner(context.sim, window=params.window, max_repeats=params.max_repeats,
                         goal_done=params.goal_done)


@hookimpl
def piloc_fallback_planners():
    return [
        Registration("none", lambda p, c: None, NoParams, "always follow the policy"),
        Registration("hybrid", _build_hybrid, HybridParams,
                     "when stuck, plan on the agent's own map to the nearest frontier (or stalest cell)"),
    ]
