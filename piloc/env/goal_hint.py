"""The Frontier goal hint: the Frontier baseline's next move for every agent, as an observation.

``plan_hint_source=frontier-goal`` (an option of the egocentric model,
:mod:`piloc.train.egocentric`) gives the actor, in place of the memoryless
nearest-frontier hint of :mod:`piloc.train.plan_hint`, what the Frontier
baseline (:class:`piloc.eval.frontier.FrontierPolicy`) would do next if it
were driving the agent from where it stands: walk to a goal it holds until
the goal has been seen, the nearest frontier that no teammate in comm range
has claimed (or, once the map has none, the stalest reachable cell). The
planner runs beside the policy, never in its place: it reads the agents'
own obstacle maps and the claims of agents that can talk, so execution
stays decentralised, and its goals follow the agents wherever the policy
takes them (a path is searched anew from the agent's cell every step).

:class:`GoalHint` is built by :func:`piloc.env.build.make_env` when the
experiment's model asks for it, and the environment keeps
``observation["goal_hint"]`` (float32 [B, U, 4], the one-hot move in the
action order, all zeros for an agent with no goal) current after every
reset, restart and step.
"""

from __future__ import annotations

import torch

from piloc.eval.frontier import FrontierPolicy

N_MOVES = 4


class GoalHint:
    """The Frontier planner run beside a policy, its next moves as one-hot hints.

    Args:
        sim: the simulator whose state the planner reads (never writes).
        options: :class:`~piloc.eval.frontier.FrontierPolicy`'s (claim range and
            radius, goal_done); the baseline's defaults when absent.
    """

    def __init__(self, sim, **options):
        self.planner = FrontierPolicy(sim, **options)
        self.hint = torch.zeros(sim.batch_size, sim.config.n_agents, N_MOVES, dtype=torch.float32,
                                device=sim.device)

    def update(self, restarted: torch.Tensor | None = None) -> torch.Tensor:
        """Plan one step for every agent and write the hints in place.

        Args:
            restarted: uint8 [B], the environments whose episode just began
                (their goals are forgotten first), or None.
        Returns:
            the hint tensor, float32 [B, U, 4] (the same storage every call).
        """
        if restarted is not None:
            self.planner.reset(restarted)
        moves = self.planner.act().to(torch.int64)                           # [B, U]
        has_goal = (self.planner.goals()[..., 0] >= 0).to(torch.float32)    # [B, U]
        self.hint.zero_()
        self.hint.scatter_(2, moves.unsqueeze(-1), has_goal.unsqueeze(-1))
        return self.hint

    def frontier_goals(self) -> torch.Tensor:
        """bool [B, U]: the agents whose current hint walks to a frontier (not to a stale cell).

        Read off the planner's plans, which :meth:`restart` and
        :meth:`load_state_dict` keep in step with the hints. These are the
        agents the ``late-frontier`` fallback would take over late in an
        episode; :mod:`piloc.train.imitation` imitates the hint on them.
        """
        return self.planner.frontier_goals()

    def restart(self, restarted: torch.Tensor) -> torch.Tensor:
        """Plan the first step of the restarted environments' new episodes, leaving the others as they were.

        The planner's kernel plans every environment at once, so the others'
        plans, search scratch and hints are put back afterwards: their agents
        already hold this step's hint, and planning it twice would let the
        second search start from the first one's scratch, which the Frontier
        baseline never does.

        Args:
            restarted: bool [B], the environments whose episode just began.
        Returns:
            the hint tensor, float32 [B, U, 4].
        """
        others = ~restarted
        planned, hint = self.planner.search.rows_state(others), self.hint[others]
        self.update(restarted.to(torch.uint8))
        self.planner.search.load_rows_state(others, planned)
        self.hint[others] = hint
        return self.hint

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The planner's goals and the current hints, for exact resume."""
        return {"planner": self.planner.state_dict(), "hint": self.hint.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.planner.load_state_dict(state["planner"])
        self.hint.copy_(state["hint"])
