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

With ``shown_from`` above 0 (the model option ``plan_hint_from``,
``model=egocentric-lean-goal-late``) the hint stays all zeros until the
episode reaches that step: the policy plays on its own early, and reads the
planner's move only late in an episode, where the ``late-frontier`` fallback
would take over. The planner still plans every step, holding the goals it
chose early in the episode, and :attr:`GoalHint.moves` holds its move
whether shown or not, for the imitation labels (:mod:`piloc.train.imitation`).
With ``fresh`` (the model option ``plan_hint_fresh``) the planner instead
forgets its goals until the hint is shown, so at ``shown_from`` it chooses
them as the ``late-frontier`` fallback does at its ``after``: nearest
unclaimed frontier from where the agent stands then, not a goal picked
early in the episode from where the policy had walked it. From that step
on its moves are that fallback's, step for step.

With ``frontier_only`` (the model option ``plan_hint_frontier_only``) the
hint is shown only to agents whose goal is a frontier, the agents that
fallback takes over; an agent whose planner walks to its stalest cell
(no reachable frontier left on its map) sees all zeros, as before
``shown_from``, and plays on its own.
"""

from __future__ import annotations

import torch

from piloc.eval.frontier import FrontierPolicy

N_MOVES = 4


class GoalHint:
    """The Frontier planner run beside a policy, its next moves as one-hot hints.

    Args:
        sim: the simulator whose state the planner reads (never writes).
        shown_from: the first episode step whose observation shows the hint
            (0: every step); before it the hint is all zeros.
        fresh: forget the planner's goals up to and including step
            ``shown_from`` (needs ``shown_from`` above 0), so the goals of
            the shown hint are chosen when it is first shown.
        frontier_only: show the hint only where the planner's goal is a
            frontier (needs ``shown_from`` above 0); where it walks to a
            stale cell the hint stays all zeros.
        options: :class:`~piloc.eval.frontier.FrontierPolicy`'s (claim range and
            radius, goal_done); the baseline's defaults when absent.
    """

    def __init__(self, sim, shown_from: int = 0, fresh: bool = False, frontier_only: bool = False, **options):
        if isinstance(shown_from, bool) or int(shown_from) != shown_from or shown_from < 0:
            raise ValueError(f"the goal hint's shown_from must be an episode step, an integer >= 0; got {shown_from!r}")
        if fresh and not shown_from:
            raise ValueError("a fresh goal hint chooses its goals when it is first shown, so it needs shown_from "
                             f"above 0; got shown_from={shown_from}")
        if frontier_only and not shown_from:
            raise ValueError("a frontier-only goal hint is shown late in an episode where its goal is a frontier, "
                             f"so it needs shown_from above 0; got shown_from={shown_from}")
        self.sim = sim
        self.shown_from = int(shown_from)
        self.fresh = bool(fresh)
        self.frontier_only = bool(frontier_only)
        self.planner = FrontierPolicy(sim, **options)
        B, U = sim.batch_size, sim.config.n_agents
        self.hint = torch.zeros(B, U, N_MOVES, dtype=torch.float32, device=sim.device)
        #: int64 [B, U]: the planner's move for every agent, shown or not (0 for an agent with no goal).
        self.moves = torch.zeros(B, U, dtype=torch.int64, device=sim.device)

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
        if self.fresh:
            # Up to the first shown step the goals are dropped before planning, so the
            # goals planned at shown_from are chosen then, as late-frontier chooses them.
            early = self.sim.step_count.to(self.hint.device) <= self.shown_from
            if bool(early.any()):
                self.planner.reset(early.to(torch.uint8))
        self.moves.copy_(self.planner.act().to(torch.int64))                 # [B, U]
        if self.frontier_only:
            shown = self.planner.frontier_goals().to(self.hint.device)       # [B, U]
        else:
            shown = self.planner.goals()[..., 0] >= 0                        # [B, U]
        if self.shown_from:
            shown &= (self.sim.step_count.to(shown.device) >= self.shown_from)[:, None]
        self.hint.zero_()
        self.hint.scatter_(2, self.moves.unsqueeze(-1), shown.to(torch.float32).unsqueeze(-1))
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
        planned, hint, moves = self.planner.search.rows_state(others), self.hint[others], self.moves[others]
        self.update(restarted.to(torch.uint8))
        self.planner.search.load_rows_state(others, planned)
        self.hint[others], self.moves[others] = hint, moves
        return self.hint

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The planner's goals, the current hints and moves, for exact resume."""
        return {"planner": self.planner.state_dict(), "hint": self.hint.clone(), "moves": self.moves.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.planner.load_state_dict(state["planner"])
        self.hint.copy_(state["hint"])
        # A state saved before moves were kept showed every hint, so its moves are the hints'.
        self.moves.copy_(state["moves"] if "moves" in state else state["hint"].argmax(-1))
