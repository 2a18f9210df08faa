"""Environment variants the simulator benchmark can time beside the bare step."""

from __future__ import annotations


def build_variant(name: str, world, maps, batch: int):
    """A :class:`PilocEnv` for benchmark variant ``name``.

    ``plugins``: the full PILOC config through the plugin system: range comm,
    the four SPEC reward terms (plus the zero-weight target-found term) and
    the hybrid fallback planner, so its row shows what plugin dispatch, the
    reward terms and the planner cost over the bare step.
    ``plugins-no-planner``: the same without the planner, isolating dispatch
    and reward terms. (Random actions make agents "stuck" far more often
    than a policy does, so the planner's share here is a worst case.)
    """
    from piloc.build import make_env
    from piloc.config import load_config

    fallbacks = {"plugins": "hybrid", "plugins-no-planner": "none"}
    if name not in fallbacks:
        raise ValueError(f"unknown benchmark variant {name!r}; known: {', '.join(fallbacks)}")
    config = load_config("piloc", [f"fallback={fallbacks[name]}", f"world.n_agents={world.n_agents}"])
    return make_env(config, batch, maps=maps)
