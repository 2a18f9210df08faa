"""Building environments from experiment configs: maps, plugins and their checks.

This is where a config's plugin names become objects: the simulator, the
comm strategy, the reward terms (with their weights) and the fallback
planner, each looked up in the plugin registry and built once, then handed
to :class:`~piloc.env.PilocEnv`. Their batched methods run in the step
loop, where every output is checked (:mod:`piloc.contract.checks`) and a
plugin that raises is reported by name.
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from piloc.config import ConfigError, with_fallback, world_config
from piloc.contract import manager as plugin_manager
from piloc.contract.api import BuildContext, CommStrategy, PluginError, RewardTerm
from piloc.env import PilocEnv, RewardSum
from piloc.sim.config import WorldConfig
from piloc.sim.simulator import Simulator


def load_maps(config: DictConfig, split: str):
    """The :class:`~piloc.maps.MapSet` an experiment uses for ``split`` ("train" or "eval")."""
    from piloc import maps as map_sources

    source = config.maps.source
    size = config.world.map_size
    if source == "dungeon":
        key = "train_split" if split == "train" else "eval_split"
        name = config.maps[key]
        if name not in map_sources.SPLITS:
            raise ValueError(f"maps.{key}={name!r} is not a dungeon split; allowed: "
                             f"{', '.join(repr(s) for s in map_sources.SPLITS)}")
        return map_sources.load_dungeon(name, size)
    if source == "rooms":
        # Evaluation maps come from the next seed, so they are never the training maps.
        seed = config.maps.seed + (0 if split == "train" else 1)
        return map_sources.generate_rooms(config.maps.count, size=size, seed=seed)
    if source == "movingai":
        if not config.maps.path:
            raise ValueError("maps.path must name a .map file or folder when maps.source=movingai")
        return map_sources.load_movingai(config.maps.path, size=size)
    raise ValueError(f"maps.source={source!r} is not known; allowed: dungeon, rooms, movingai")


def training_maps(config: DictConfig):
    """The maps training draws from, and the share of the draw that long maps get (``None`` when uniform).

    The train split, with ``maps.long_map_share`` of the draw given to the
    ``maps.long_map_fraction`` of maps whose free space reaches furthest
    (:func:`piloc.maps.difficulty.emphasise_long_maps`); the validation and
    evaluation environments never use this pool.
    """
    from piloc.maps.difficulty import emphasise_long_maps

    maps = load_maps(config, "train")
    share = float(config.maps.long_map_share)
    if share == 0.0:
        return maps, None
    return emphasise_long_maps(maps, float(config.maps.long_map_fraction), share)


def require_installed(config: DictConfig, kind: str, name: str, where: str) -> None:
    """Raise ConfigError when the plugin ``name`` that ``config`` needs at ``where`` is not installed,
    saying which distribution the config's ``plugins`` record says it came from."""
    try:
        plugin_manager.lookup(kind, name)
    except ValueError as error:
        record = config.get("plugins") or {}
        entry = record.get("rewards", {}).get(where.split(".", 1)[-1]) if kind == "reward" else record.get(kind)
        source = ""
        if entry and entry.get("name") == name:
            source = (f" The config was made with it from {entry.get('distribution')} {entry.get('version')} "
                      f"(plugin {entry.get('plugin')!r}): install that distribution.")
        raise ConfigError(f"{where}: {kind} plugin {name!r} is not installed. {error}.{source}") from error


def make_env(config: DictConfig, batch_size: int, split: str = "train", *, autoreset: bool = True,
             fallback: str | None = None, maps=None, world: WorldConfig | None = None, threads: int | None = None,
             backend: str | None = None, goal_hint: bool | None = None,
             goal_hint_from: int | None = None, goal_hint_fresh: bool | None = None,
             goal_hint_frontier_only: bool | None = None) -> PilocEnv:
    """The one way to build a :class:`PilocEnv`: an experiment config's world, maps and plugins.

    Args:
        config: an experiment config from :func:`piloc.config.load_config`.
        batch_size: ``B``.
        split: "train" or "eval", which of the config's map splits to use.
        autoreset: see :class:`PilocEnv`.
        fallback: override the config's fallback planner by name ("none", "hybrid", ...),
            exactly as the override ``fallback=NAME`` would (:func:`piloc.config.with_fallback`).
        maps: use these maps (a ``MapSet`` or bool [M, N, N]) instead of the config's.
        world: use these world settings instead of the config's ``world`` section.
        threads: Taichi CPU threads (results do not depend on it).
        backend: Taichi backend, "cpu", "cuda" or "vulkan" (default: the world's ``backend``).
        goal_hint: plan the Frontier goal hint (``observation["goal_hint"]``,
            :mod:`piloc.env.goal_hint`); default (None): when the config's model
            reads it (``plan_hint_source=frontier-goal``) or its trainer imitates
            it (``train.imitation_weight`` above 0). The evaluator asks for
            it when the policy it plays reads it, whatever the experiment's model.
        goal_hint_from: the first episode step whose observation shows the
            goal hint (:class:`~piloc.env.goal_hint.GoalHint`'s ``shown_from``);
            default (None): the config's model's ``plan_hint_from``. The
            evaluator passes the played policy's own.
        goal_hint_fresh: choose the hint's goals afresh when it is first
            shown (``GoalHint``'s ``fresh``); default (None): the config's
            model's ``plan_hint_fresh``. The evaluator passes the policy's own.
        goal_hint_frontier_only: show the hint only where its goal is a
            frontier (``GoalHint``'s ``frontier_only``); default (None): the
            config's model's ``plan_hint_frontier_only``. The evaluator passes
            the policy's own.
    """
    plugin_manager.require_healthy()
    world = world.validate() if world is not None else world_config(config)
    map_set = maps if maps is not None else load_maps(config, split)
    grids, names = (map_set.grids, map_set.names) if hasattr(map_set, "grids") else (map_set, None)
    sim = Simulator(world, grids, batch_size, backend=backend or world.backend, threads=threads, map_names=names)
    context = BuildContext(world=world, batch_size=sim.batch_size, device=sim.device, sim=sim)

    comm_name = config.comm.name
    require_installed(config, "comm", comm_name, "comm")
    comm_plugin = plugin_manager.lookup("comm", comm_name).plugin
    comm = plugin_manager.build("comm", comm_name, config.comm.params, context)
    if not isinstance(comm, CommStrategy):
        raise PluginError(f"comm strategy {comm_name!r} (plugin {comm_plugin!r}) was built as "
                          f"{type(comm).__name__}; its builder must return a piloc.contract.api.CommStrategy")
    comm.bind(context)
    names_by_role = {"comm strategy": f"{comm_name} ({comm_plugin})"}

    terms = []
    for label, choice in config.rewards.items():
        require_installed(config, "reward", choice.name, f"rewards.{label}")
        provided = plugin_manager.lookup("reward", choice.name)
        term = plugin_manager.build("reward", choice.name, choice.params, context)
        if not isinstance(term, RewardTerm):
            raise PluginError(f"reward term {choice.name!r} (plugin {provided.plugin!r}) was built as "
                              f"{type(term).__name__}; its builder must return a piloc.contract.api.RewardTerm")
        terms.append((str(label), provided.plugin, float(choice.weight), term))
    try:
        reward = RewardSum(terms, sim.batch_size, world.n_agents)
    except ValueError as error:
        raise ConfigError(f"rewards: {error}") from error

    choice = with_fallback(config, fallback).fallback
    require_installed(config, "fallback", choice.name, "fallback")
    planner = plugin_manager.build("fallback", choice.name, choice.params, context)
    names_by_role["fallback planner"] = f"{choice.name} ({plugin_manager.lookup('fallback', choice.name).plugin})"

    observers = [observer for _, found in plugin_manager.call_each("piloc_observers", context=context)
                 for observer in (found or [])]
    return PilocEnv(sim, comm=comm, reward=reward, planner=planner, observers=observers, autoreset=autoreset,
                    plugin_names=names_by_role, goal_hint=_goal_hint(config, sim, goal_hint, goal_hint_from, goal_hint_fresh,
                                         goal_hint_frontier_only))


def _goal_hint(config, sim, wanted: bool | None, shown_from: int | None, fresh: bool | None,
               frontier_only: bool | None):
    """A :class:`~piloc.env.goal_hint.GoalHint` when wanted (by default: when the config's model reads it), else None."""
    if wanted is False:
        return None
    source = OmegaConf.select(config, "train.network.egocentric.plan_hint_source", default="own-map")
    # MAPPO's imitation term (piloc.train.imitation) learns from the hint's moves.
    imitating = bool(OmegaConf.select(config, "train.imitation_weight", default=0.0))
    if wanted is None and source != "frontier-goal" and not imitating:
        return None
    from piloc.env.goal_hint import GoalHint

    if shown_from is None:
        shown_from = OmegaConf.select(config, "train.network.egocentric.plan_hint_from", default=0)
    if fresh is None:
        fresh = OmegaConf.select(config, "train.network.egocentric.plan_hint_fresh", default=False)
    if frontier_only is None:
        frontier_only = OmegaConf.select(config, "train.network.egocentric.plan_hint_frontier_only", default=False)
    try:
        return GoalHint(sim, shown_from=shown_from, fresh=bool(fresh), frontier_only=bool(frontier_only))
    except ValueError as error:
        raise ConfigError(f"goal_hint_from / train.network.egocentric.plan_hint_from: {error}") from error
