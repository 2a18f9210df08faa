"""The Frontier baseline: every agent walks to its nearest frontier on its own map (Yamauchi 1997).

Built on the engine's batched search (:mod:`piloc.sim.search`); the
evaluator drives it through :class:`piloc.eval.policies.FrontierBaseline`.

This module must not use ``from __future__ import annotations``: it shares
the search module's Taichi types.
"""

import torch

from piloc.sim.search import GOAL, KIND, KIND_FRONTIER, OUT, TASK_FRONTIER, GridSearch


class FrontierPolicy:
    """The Frontier baseline: nearest-frontier exploration (Yamauchi 1998), one agent per map.

    Each agent plans on its *own* obstacle map (maps are shared only by the
    environment's comm strategy). It holds a goal, the nearest frontier on
    its map or, once no frontier is reachable, the stalest reachable cell
    (largest time mark, nearest first), and takes the first action of a
    shortest path to it, searched anew every step. When the goal is done
    (reached, known-blocked, unreachable or seen since it was chosen; module
    doc) the agent chooses the next goal in the same call.

    Coordination: agents choose in index order, and a new goal avoids cells
    *claimed* by the other agents of its environment, i.e. within
    ``claim_radius`` of the goal of an agent within ``claim_range`` of it
    (goals are only known to agents that can talk, as with range comm).
    When every frontier is claimed the agent takes the nearest claimed
    frontier (exploring beats revisiting), and likewise among stalest cells.
    Claims keep two agents that talk from walking to the same frontier, as
    careful multi-robot frontier implementations do; Yamauchi's robots chose
    independently. On 250 test-split dungeon episodes (seed 7, 2 agents, 6
    targets, 250 steps) claims raised success from 97.6% to 99.6% and cut
    the mean steps from 117.6 to 107.2.

    Args:
        sim: the simulator whose state is read (never written).
        claim_range: cells between agents for claims to be seen; default
            ``comm_range`` of the world; ``math.inf`` everywhere, negative off.
        claim_radius: cells around a claimed goal that are claimed too;
            default the view radius (what the other agent will see from there).
        goal_done: ``"seen"`` (default) or ``"explored"``; see :func:`planning_settings`.

    Call :meth:`act` after every ``env.reset`` and ``env.step``: plans of an
    environment that started a new episode are dropped on their own (the
    kernel compares the seed, episode, map and step), and :meth:`reset`
    drops them explicitly.
    """

    def __init__(self, sim, claim_range: float | None = None, claim_radius: float | None = None,
                 goal_done: str = "seen"):
        config = sim.config
        self.claim_range = float(config.comm_range if claim_range is None else claim_range)
        self.claim_radius = float(config.view_radius if claim_radius is None else claim_radius)
        self.search = GridSearch(sim, claim_range=self.claim_range, claim_radius=self.claim_radius,
                                 goal_done=goal_done)

    def reset(self, mask: torch.Tensor) -> None:
        """Forget the goals of the masked environments (uint8 [B])."""
        self.search.forget(mask)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.search.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.search.load_state_dict(state)

    def act(self) -> torch.Tensor:
        """int32 [B, U]: every agent's next action (0 for an agent with nowhere to go)."""
        self.search.run(TASK_FRONTIER)
        return self.search.plans[..., OUT].clone(memory_format=torch.contiguous_format)

    def goals(self) -> torch.Tensor:
        """int32 [B, U, 2]: each agent's goal (row, col), -1 when it has none."""
        return self.search.goals()

    def frontier_goals(self) -> torch.Tensor:
        """bool [B, U]: the agents whose goal is a frontier (not the stalest cell, not none)."""
        plans = self.search.plans
        return (plans[..., GOAL] >= 0) & (plans[..., KIND] == KIND_FRONTIER)
