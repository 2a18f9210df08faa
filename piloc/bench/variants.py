"""Environment variants the simulator benchmark can time beside the bare step."""

from __future__ import annotations


def build_variant(name: str, world, maps, batch: int):
    """A :class:`PilocEnv` for benchmark variant ``name``, built by :func:`piloc.env.build.make_env`.

    ``bare``: the ``piloc`` experiment without a fallback planner (range comm
    and the paper's reward terms, which the step kernel computes); every
    environment is built this way, so this is also the default.
    ``plugins``: the same with the hybrid fallback planner, so its row shows
    what the planner costs over the bare step (random actions make agents
    "stuck" far more often than a policy does, so this is a worst case).
    ``plugins-no-planner``: the same as ``bare`` (kept so older tables can
    be rerun with their variant names).
    """
    from piloc.config import load_config
    from piloc.env.build import make_env

    fallbacks = {"bare": "none", "plugins": "hybrid", "plugins-no-planner": "none"}
    if name not in fallbacks:
        raise ValueError(f"unknown benchmark variant {name!r}; known: {', '.join(fallbacks)}")
    config = load_config("piloc", [f"fallback={fallbacks[name]}", f"world.n_agents={world.n_agents}",
                                   f"world.backend={world.backend}"])
    return make_env(config, batch, maps=maps)
