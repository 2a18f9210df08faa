"""Every hook a piloc plugin can implement.

A plugin is a module (or object) registered under the ``piloc`` entry-point
group; the built-in plugins in ``plugins/`` register exactly the same way.
Hooks are called once, when an environment, evaluator or trainer is built.
They return *registrations*: a name, a parameter schema and a builder. The
objects the builders return have batched methods, and only those run in the
step loop, once per step for the whole batch, never per agent.

Every hook here collects results from all plugins (none is ``firstresult``);
a name registered twice within one kind is an error that names both plugins.
Hook implementations must not give their arguments default values: pluggy
ignores them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from piloc.contract.api import Registration

hookspec = pluggy.HookspecMarker("piloc")
hookimpl = pluggy.HookimplMarker("piloc")


# --------------------------------------------------------------------------
# Communication: which agents exchange maps each step
# --------------------------------------------------------------------------
@hookspec
def piloc_comm_strategies() -> list[Registration]:
    """Register communication strategies.

    Called when the plugin manager is first asked for comm strategies, to
    learn the names on offer.
    Each registration's builder receives the strategy's validated
    parameters and a :class:`~piloc.contract.api.BuildContext` and returns a
    :class:`~piloc.contract.api.CommStrategy`, whose ``links`` method runs
    once per step after the moves and before sensing.

    Returns:
        a list of :class:`~piloc.contract.api.Registration`; results of all
        plugins are combined.
    """


# --------------------------------------------------------------------------
# Rewards: terms summed into each agent's reward
# --------------------------------------------------------------------------
@hookspec
def piloc_reward_terms() -> list[Registration]:
    """Register reward terms.

    Called when the plugin manager is first asked for reward terms. Each
    registration's builder returns a :class:`~piloc.contract.api.RewardTerm`;
    every step the environment sums ``weight * term(quantities)`` over the
    terms its config lists. The weight comes from the config, not the term.

    Returns:
        a list of :class:`~piloc.contract.api.Registration`; results of all
        plugins are combined.
    """


# --------------------------------------------------------------------------
# Fallback planners: when and how an agent stops following its policy
# --------------------------------------------------------------------------
@hookspec
def piloc_fallback_planners() -> list[Registration]:
    """Register fallback planners.

    Called when the plugin manager is first asked for fallback planners.
    Each registration's builder returns a
    :class:`~piloc.contract.api.FallbackPlanner`, which sees the policy's
    actions before every step and may replace some of them.

    Returns:
        a list of :class:`~piloc.contract.api.Registration`; results of all
        plugins are combined.
    """


# --------------------------------------------------------------------------
# Observers: episode ends and training logs
# --------------------------------------------------------------------------
@hookspec
def piloc_observers(context: object) -> list[object]:
    """Return observers for an environment or trainer being built.

    Called once per build with that build's context: a
    :class:`~piloc.contract.api.BuildContext` for an environment, or a
    :class:`~piloc.contract.api.TrainContext` for a trainer. An observer may
    define ``on_episode_end(episodes: EpisodeBatch)``, called after every
    step in which at least one episode ended, and
    ``on_training_log(step: int, metrics: dict[str, float])``, called after
    every training update with that update's metrics row (``metrics.csv``'s columns).

    Returns:
        a list of observer objects (possibly empty); results of all plugins
        are combined.
    """
