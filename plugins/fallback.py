"""Built-in fallback planners: ``none``, ``hybrid`` (SPEC "Hybrid decision mechanism") and ``late-frontier``.

The hybrid planner is a plugin like any other: it builds on the engine's
batched search (:mod:`piloc.sim.search`) and reads the simulator's state
through its :class:`~piloc.contract.api.BuildContext`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from piloc.contract.api import FallbackPlanner, Registration
from piloc.contract.hookspecs import hookimpl
from piloc.sim import kernels as K
from piloc.sim.search import ACTION, OUT, TASK_HYBRID, GridSearch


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
    if params.goal_done not in ("seen", "explored"):
        raise ValueError(f"fallback.params.goal_done={params.goal_done!r}; allowed: seen, explored")
    return HybridPlanner(context.sim, window=params.window, max_repeats=params.max_repeats,
                         goal_done=params.goal_done)


class HybridPlanner(FallbackPlanner):
    """SPEC's hybrid decision mechanism, as a :class:`~piloc.contract.api.FallbackPlanner`.

    An agent is *stuck* when its current cell occurs more than
    ``max_repeats`` times among its last ``window`` positions (its cell now
    included; right after a reset only the positions of this episode count,
    so a fresh start is not a repeat). A stuck agent that is not planning
    chooses a goal on its own obstacle map: the nearest frontier, else the
    stalest reachable known-free cell (:mod:`piloc.sim.search`). While it has a goal it
    takes the first action of a shortest path from its current cell, searched
    anew every step, until the goal is done (:mod:`piloc.sim.search`: reached,
    known-blocked, unreachable or seen since the plan was made); at that call
    it hands back, and the policy's action is executed. A stuck agent with
    no reachable goal keeps the policy's action.

    Args:
        sim: the simulator whose state is read (never written).
        window: positions looked back over, 1 to ``history_length``.
        max_repeats: repeats of the current cell allowed in the window.
        goal_done: ``"seen"`` (default, SPEC) or ``"explored"``; see
            :func:`planning_settings`. With "seen" a frontier goal that is in
            view when chosen (the usual case) is handed back as soon as it is
            seen again, often after one step; "explored" keeps the plan until
            the cells beyond the frontier are known.

    Cost per :meth:`override`: one kernel launch; agents neither stuck nor
    planning cost a few reads of their history.
    """

    def __init__(self, sim, window: int = 10, max_repeats: int = 3, goal_done: str = "seen"):
        history = sim.config.history_length
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or not 1 <= window <= history:
            raise ValueError(
                f"hybrid planner window={window!r} must be an integer from 1 to world.history_length={history} "
                f"(the positions the simulator remembers); raise history_length or lower the window"
            )
        if isinstance(max_repeats, bool) or not isinstance(max_repeats, (int, np.integer)) or max_repeats < 0:
            raise ValueError(f"hybrid planner max_repeats={max_repeats!r} must be a non-negative integer")
        self.window, self.max_repeats = int(window), int(max_repeats)
        self.search = GridSearch(sim, window=self.window, max_repeats=self.max_repeats, goal_done=goal_done)

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the plans of the environments whose episode restarted (uint8 [B])."""
        self.search.forget(mask)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The planner's plans and search scratch, for exact resume."""
        return self.search.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.search.load_state_dict(state)

    def override(self, actions: torch.Tensor) -> torch.Tensor:
        """The actions to execute now.

        Args:
            actions: int32 [B, U], the policy's choice.
        Returns:
            int32 [B, U]: the planner's action for agents following a plan,
            ``actions`` elsewhere (a new tensor).
        """
        self.search.run(TASK_HYBRID, torch.as_tensor(actions, device=self.search.plans.device))
        return self.search.plans[..., OUT].clone(memory_format=torch.contiguous_format)

    def active(self) -> torch.Tensor:
        """bool [B, U]: which agents followed the planner at the last :meth:`override`."""
        return self.search.plans[..., ACTION] >= 0

    def goals(self) -> torch.Tensor:
        """int32 [B, U, 2]: the goal (row, col) of each planning agent, -1 for the others."""
        return self.search.goals()


@dataclass
class LateFrontierParams:
    #: Step of the episode from which an agent with a reachable frontier walks to it.
    after: int = 75


def _build_late_frontier(params: LateFrontierParams, context):
    return LateFrontierPlanner(context.sim, after=params.after)


class LateFrontierPlanner(FallbackPlanner):
    """From step ``after`` of an episode on, every agent that still has a frontier goes to it as Frontier would.

    The learned policy's failures and the Frontier baseline's lie on
    different scenarios: the policy's mostly end with a room nobody in the
    team ever saw, Frontier's with a target moving about in a part of the
    map seen long ago. This planner leaves the policy in charge for the
    first ``after`` steps and, after them, wherever its agent's own map has
    no reachable frontier left (there the policy's search of the seen map
    beats Frontier's walk to the stalest cell); an agent with a reachable
    frontier follows the Frontier baseline's move
    (:class:`piloc.eval.frontier.FrontierPolicy`: nearest frontier on its own
    map, goals claimed between agents that can talk).

    Args:
        sim: the simulator whose state is read (never written).
        after: the step ``t`` (0 at the reset) from which agents may be taken
            over, a non-negative integer; one at or past the episode's
            ``max_steps`` (a short curriculum stage, say) never takes over.

    Cost per :meth:`override`: nothing before step ``after`` in every
    environment; from then on one Frontier search launch.
    """

    def __init__(self, sim, after: int = 75):
        from piloc.eval.frontier import FrontierPolicy  # it shares the search module's Taichi types

        if isinstance(after, bool) or not isinstance(after, (int, np.integer)) or after < 0:
            raise ValueError(f"late-frontier planner after={after!r} must be a non-negative integer step "
                             f"(0 takes over from the first step; world.max_steps={sim.config.max_steps} or more, "
                             "never)")
        self.sim, self.after = sim, int(after)
        self.frontier = FrontierPolicy(sim)
        self._active = torch.zeros(sim.batch_size, sim.config.n_agents, dtype=torch.bool, device=sim.device)

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the Frontier goals of the environments whose episode restarted (uint8 [B])."""
        self.frontier.reset(mask)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The Frontier planner's goals and search scratch, for exact resume (who is taken over is
        decided anew at every :meth:`override`)."""
        return self.frontier.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.frontier.load_state_dict(state)

    def override(self, actions: torch.Tensor) -> torch.Tensor:
        """The actions to execute now.

        Args:
            actions: int32 [B, U], the policy's choice.
        Returns:
            int32 [B, U]: the Frontier move of agents in a late environment
            whose goal is a frontier, ``actions`` elsewhere (a new tensor).
        """
        actions = torch.as_tensor(actions, device=self._active.device).to(torch.int32)
        late = self.sim.env_info[:, K.ENV_T] >= self.after
        if not bool(late.any()):
            self._active.zero_()
            return actions.clone()
        moves = self.frontier.act()
        exploring = late[:, None] & self.frontier.frontier_goals()
        self._active.copy_(exploring)
        return torch.where(exploring, moves, actions)

    def active(self) -> torch.Tensor:
        """bool [B, U]: which agents followed a frontier at the last :meth:`override`."""
        return self._active.clone()

    def goals(self) -> torch.Tensor:
        """int32 [B, U, 2]: the frontier goal (row, col) of each agent taken over, -1 for the others."""
        return torch.where(self._active[..., None], self.frontier.goals(), -1)


@hookimpl
def piloc_fallback_planners():
    return [
        Registration("none", lambda p, c: None, NoParams, "always follow the policy"),
        Registration("hybrid", _build_hybrid, HybridParams,
                     "when stuck, plan on the agent's own map to the nearest frontier (or stalest cell)"),
        Registration("late-frontier", _build_late_frontier, LateFrontierParams,
                     "from step `after` on, agents with a reachable frontier walk to it as Frontier would"),
    ]
