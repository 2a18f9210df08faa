"""Building environments from experiment configs: maps, plugins and their checks.

This is where a config's plugin names become objects: the comm strategy,
the reward terms (with their weights) and the fallback planner, each looked
up in the plugin registry and built once. Their batched methods then run in
the step loop. The first time each plugin's output is used it is checked
for shape and dtype, and a plugin that raises is reported by name.
"""

from __future__ import annotations

import torch
from omegaconf import DictConfig

from piloc import plugin_manager
from piloc.config import world_config
from piloc.env import PilocEnv
from piloc.plugin_api import BuildContext, PluginError


def load_maps(config: DictConfig, split: str):
    """The :class:`~piloc.maps.MapSet` an experiment uses for ``split`` ("train" or "eval")."""
    from piloc import maps as map_sources

    source = config.maps.source
    size = config.world.map_size
    if source == "dungeon":
        name = config.maps.train_split if split == "train" else config.maps.eval_split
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


class WeightedRewards:
    """Sum of ``weight * term(quantities)`` over the configured reward terms.

    Each term's output is checked (float32 [B, U]) on every call; the check
    is a few attribute reads, and it turns a plugin's broadcasting bug into
    an error on the first step that names the plugin.
    """

    def __init__(self, terms: list[tuple[str, str, float, object]], batch_size: int, n_agents: int):
        self.terms = terms
        self.shape = (batch_size, n_agents)

    def __call__(self, quantities: dict[str, torch.Tensor]) -> torch.Tensor:
        total = None
        for label, plugin, weight, term in self.terms:
            try:
                value = term(quantities)
            except Exception as error:  # noqa: BLE001 - re-raised naming the plugin
                raise PluginError(f"reward term {label!r} from plugin {plugin!r} raised: {error}") from error
            if not isinstance(value, torch.Tensor) or tuple(value.shape) != self.shape or value.dtype != torch.float32:
                got = f"{value.dtype} {tuple(value.shape)}" if isinstance(value, torch.Tensor) else type(value).__name__
                raise PluginError(
                    f"reward term {label!r} from plugin {plugin!r} must return float32 of shape "
                    f"{self.shape}, got {got}"
                )
            total = weight * value if total is None else total + weight * value
        if total is None:
            return torch.zeros(self.shape, dtype=torch.float32, device=next(iter(quantities.values())).device)
        return total


def make_env(config: DictConfig, batch_size: int, split: str = "train", *, autoreset: bool = True,
             fallback: str | None = None, maps=None, threads: int | None = None) -> PilocEnv:
    """A :class:`PilocEnv` with the plugins a config names.

    Args:
        config: an experiment config from :func:`piloc.config.load_config`.
        batch_size: ``B``.
        split: "train" or "eval", which of the config's map splits to use.
        autoreset: see :class:`PilocEnv`.
        fallback: override the config's fallback planner by name ("none", "hybrid", ...).
        maps: use these maps instead of the config's.
    """
    world = world_config(config)
    map_set = maps if maps is not None else load_maps(config, split)
    env = PilocEnv(world, map_set, batch_size, autoreset=autoreset, threads=threads)
    context = BuildContext(world=world, batch_size=env.batch_size, device=env.device, sim=env.sim)

    comm_name = config.comm.name
    env.comm = plugin_manager.build("comm", comm_name, config.comm.params, context)
    if hasattr(env.comm, "bind"):
        env.comm.bind(context)
    names = {"comm strategy": f"{comm_name} ({plugin_manager.lookup('comm', comm_name).plugin})"}

    terms = []
    for label, choice in config.rewards.items():
        provided = plugin_manager.lookup("reward", choice.name)
        term = plugin_manager.build("reward", choice.name, choice.params, context)
        terms.append((str(label), provided.plugin, float(choice.weight), term))
    env.reward_fn = WeightedRewards(terms, env.batch_size, world.n_agents)

    planner_name = fallback if fallback is not None else config.fallback.name
    params = config.fallback.params if planner_name == config.fallback.name else {}
    env.planner = plugin_manager.build("fallback", planner_name, params, context)
    names["fallback planner"] = f"{planner_name} ({plugin_manager.lookup('fallback', planner_name).plugin})"

    for plugin, observers in plugin_manager.call_each("piloc_observers", context=context):
        env.observers.extend(observers or [])
    env.plugin_names = names
    return env
