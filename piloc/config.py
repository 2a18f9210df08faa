"""Experiment configs: dataclass schemas, YAML files under ``configs/``, ``key=value`` overrides.

An experiment file (``configs/experiment/NAME.yaml``) may start with a
``defaults`` list that picks one file per group, BenchMARL style::

    defaults:
      - comm: range          # configs/comm/range.yaml becomes the `comm` section
      - rewards: paper
      - fallback: none

Then come the file's own values, then the command line's. A command-line
override is either a group choice (``comm=lossy``) or a dotted key
(``comm.params.drop_probability=0.3``, ``world.n_agents=3``). Everything is
checked against :class:`ExperimentConfig`: a misspelled key is an error that
names it and suggests the closest valid key; a wrong type names the key and
the type it needs. Plugin parameters are checked against the plugin's own
schema when the plugin is built.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import (
    ConfigAttributeError,
    ConfigKeyError,
    OmegaConfBaseException,
    ValidationError,
)

from piloc.contract import manager as plugin_manager
from piloc.eval.config import EvalConfig
from piloc.sim.config import WorldConfig
from piloc.train.config import TrainConfig
from piloc.validation import ConfigError, validate_params

__all__ = ["ExperimentConfig", "MapsConfig", "PluginChoice", "RewardChoice", "ConfigError", "load_config",
           "train_config", "world_config", "validate_params", "experiment_names", "group_choices", "to_yaml"]


def _config_root() -> Path:
    """The ``configs/`` folder: the checkout's when run from one, else the installed copy."""
    import piloc_configs

    return Path(piloc_configs.__file__).resolve().parent


CONFIG_ROOT = _config_root()
GROUPS = ("comm", "rewards", "fallback", "model", "algo", "train", "eval")
#: Groups whose file fills a nested section rather than the section of their own name.
GROUP_SECTIONS = {"model": ("train", "network"), "algo": ("train",)}
# Groups whose choice may also be any installed plugin of this kind.
PLUGIN_GROUPS = {"comm": "comm", "fallback": "fallback"}
#: Groups that are presets of a few keys: chosen over a file that spells their section
#: out (a run's config.yaml), they change only their keys. Every other group's file is
#: a whole choice (a plugin and its options, a network) and replaces its section.
PRESET_GROUPS = ("train", "algo")


@dataclass
class MapsConfig:
    """Which maps an experiment uses."""

    #: "dungeon" (the shipped data set), "rooms" (procedural) or "movingai".
    source: str = "dungeon"
    #: Split trained on (dungeon: "train" or "test").
    train_split: str = "train"
    #: Split evaluated on.
    eval_split: str = "test"
    #: For source=movingai: a .map file or a folder of them.
    path: str = ""
    #: For source=rooms: how many maps to generate, and their seed.
    count: int = 256
    seed: int = 0
    #: Training's draw only (validation and evaluation always draw uniformly): the
    #: share of training episodes played on the long maps (piloc.maps.difficulty,
    #: docs/how-to/train.md "Long maps more often"); 0 draws every map equally often.
    long_map_share: float = 0.0
    #: Which training maps are long: this fraction of them, those whose free space
    #: has the largest diameter.
    long_map_fraction: float = 0.2


@dataclass
class PluginChoice:
    """A mechanism picked by name, with its parameters."""

    #: The registered name (``piloc plugins`` lists them).
    name: str = "none"
    #: Parameters, checked against the plugin's schema when it is built.
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class RewardChoice:
    """One reward term in the sum: which term, its weight and its parameters."""

    #: The registered reward term name.
    name: str = ""
    #: Multiplies the term's value.
    weight: float = 1.0
    #: Parameters, checked against the term's schema when it is built.
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class ExperimentConfig:
    """Everything one experiment needs. Sections match the ``configs/`` groups."""

    #: A short name for run folders and tables.
    name: str = "piloc"
    #: One line saying what this variant is.
    description: str = ""
    world: WorldConfig = field(default_factory=WorldConfig)
    maps: MapsConfig = field(default_factory=MapsConfig)
    comm: PluginChoice = field(default_factory=lambda: PluginChoice(name="range"))
    #: Reward terms by label; each entry picks a term, a weight and parameters.
    rewards: dict[str, RewardChoice] = field(default_factory=dict)
    fallback: PluginChoice = field(default_factory=PluginChoice)
    train: TrainConfig = field(default_factory=TrainConfig)
    #: Evaluation settings (SPEC's protocol by default; piloc.eval.config.EvalConfig).
    eval: EvalConfig = field(default_factory=EvalConfig)
    #: Written by piloc, read by nobody when building: which plugin, distribution and
    #: version each comm / reward / fallback choice resolved to (see resolve_plugins).
    plugins: dict[str, Any] = field(default_factory=dict)


def schema() -> DictConfig:
    """The structured (typed) empty experiment config."""
    return OmegaConf.structured(ExperimentConfig)


def experiment_names() -> list[str]:
    return sorted(path.stem for path in (CONFIG_ROOT / "experiment").glob("*.yaml"))


def group_choices(group: str) -> list[str]:
    return sorted(path.stem for path in (CONFIG_ROOT / group).glob("*.yaml"))


def _read_yaml(path: Path) -> DictConfig:
    try:
        loaded = OmegaConf.load(path)
    except OmegaConfBaseException as error:
        raise ConfigError(f"{path}: {error}") from error
    if not isinstance(loaded, DictConfig):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return loaded


def _group_file(group: str, choice: str) -> DictConfig:
    if group not in GROUPS:
        raise ConfigError(f"unknown config group {group!r}; groups are {', '.join(GROUPS)}")
    path = CONFIG_ROOT / group / f"{choice}.yaml"
    if path.exists():
        return _read_yaml(path)
    files = group_choices(group)
    if group in PLUGIN_GROUPS:
        # A plugin without a shipped file (a third-party one, say) is chosen with its defaults.
        plugin_manager.require_healthy()
        installed = sorted(plugin_manager.registry(PLUGIN_GROUPS[group]))
        if choice in installed:
            return OmegaConf.create({"name": choice})
        close = difflib.get_close_matches(choice, sorted(set(installed) | set(files)), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(
            f"{group}={choice}: no installed {group} plugin and no configs/{group}/{choice}.yaml{hint} "
            f"Installed {group} plugins: {', '.join(installed) or 'none'} (`piloc plugins` lists them; "
            "a plugin distribution must be pip-installed to be found)"
        )
    close = difflib.get_close_matches(choice, files, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"no {group} config named {choice!r}{hint} Available: {', '.join(files)}")


def _experiment_path(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    candidate = CONFIG_ROOT / "experiment" / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    raise ConfigError(
        f"no experiment config {name_or_path!r}: not a YAML file and not one of "
        f"{', '.join(experiment_names())}"
    )


def _suggest(key: str, node: DictConfig | None) -> str:
    if node is None:
        return ""
    close = difflib.get_close_matches(key.split(".")[-1], [str(k) for k in node.keys()], n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def _merge(base: DictConfig, update, where: str) -> DictConfig:
    try:
        return OmegaConf.merge(base, update)
    except (ConfigKeyError, ConfigAttributeError) as error:
        key = error.full_key or getattr(error, "key", "") or "?"
        parent = OmegaConf.select(base, ".".join(str(key).split(".")[:-1])) if "." in str(key) else base
        raise ConfigError(f"{where}: unknown key {key!r}{_suggest(str(key), parent if isinstance(parent, DictConfig) else None)}") from error
    except ValidationError as error:
        raise ConfigError(f"{where}: key {error.full_key!r}: {error.msg.splitlines()[0]}") from error


def _sections(group: str) -> tuple[str, ...]:
    """The nested section a group's file fills, e.g. ``("train", "network")`` for ``model``."""
    return GROUP_SECTIONS.get(group, (group,))


def _group_content(group: str, choice: str) -> DictConfig:
    """``group/choice.yaml`` nested under the section(s) it fills, e.g. ``{"train": {"network": ...}}``."""
    content = _group_file(group, choice)
    for section in reversed(_sections(group)):
        content = {section: content}
    return OmegaConf.create(content)


def _choose_over(config: DictConfig, group: str, choice: str) -> DictConfig:
    """``config`` with ``group=choice`` applied on top of sections it already spells out.

    A preset group (:data:`PRESET_GROUPS`) merges its keys in; any other group's
    section is replaced by the schema's defaults plus the choice's file, so
    ``comm=global`` over a run's ``comm: {name: range, params: ...}`` does not
    keep the range plugin's options.
    """
    where = f"{group}/{choice}.yaml"
    if group in PRESET_GROUPS:
        return _merge(config, _group_content(group, choice), where)
    fresh = _merge(schema(), _group_content(group, choice), where)
    section = ".".join(_sections(group))
    OmegaConf.update(config, section, OmegaConf.select(fresh, section), merge=False)
    return config


def load_config(name_or_path: str = "piloc", overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """Compose, merge and check an experiment config.

    Args:
        name_or_path: an experiment name under ``configs/experiment`` or a YAML path.
        overrides: ``group=choice`` or ``dotted.key=value`` strings, applied last.
            A group choice replaces the one in the file's ``defaults`` list, so
            the file's own keys still apply over it; for a group the list does
            not name but the file spells out (a run's ``config.yaml``), the
            choice is applied over the file instead (see :func:`_choose_over`).
    Returns:
        a typed (structured) OmegaConf config of :class:`ExperimentConfig`.
    Raises:
        ConfigError naming the offending file, key or choice.
    """
    path = _experiment_path(name_or_path)
    experiment = _read_yaml(path)
    choices: dict[str, str] = {}
    defaults = experiment.pop("defaults", []) if "defaults" in experiment else []
    for entry in defaults:
        if not isinstance(entry, DictConfig) or len(entry) != 1:
            raise ConfigError(f"{path}: each defaults entry must look like 'group: choice', got {entry}")
        (group, choice), = entry.items()
        choices[str(group)] = str(choice)
    listed = set(choices)
    dotted: list[str] = []
    for override in overrides:
        if "=" not in override:
            raise ConfigError(f"override {override!r} must look like key=value or group=choice")
        key, value = override.split("=", 1)
        if key in GROUPS and "." not in key:
            choices[key] = value
        else:
            dotted.append(override)
    # A choice the file's defaults list names is composed under the file (the file's
    # own keys win, as they do over its defaults); a choice for a section the file
    # spells out itself (a run's config.yaml has no defaults list) must come after
    # it, or the file would silently undo it.
    late = {group: choice for group, choice in choices.items()
            if group not in listed and OmegaConf.select(experiment, ".".join(_sections(group))) is not None}
    config = schema()
    for group, choice in choices.items():
        if group not in late:
            config = _merge(config, _group_content(group, choice), f"{group}/{choice}.yaml")
    config = _merge(config, experiment, str(path))
    for group, choice in late.items():
        config = _choose_over(config, group, choice)
    if dotted:
        try:
            update = OmegaConf.from_dotlist(dotted)
        except OmegaConfBaseException as error:
            raise ConfigError(f"bad override: {error}") from error
        config = _merge(config, update, "command line")
    world = OmegaConf.to_object(config.world)
    try:
        world.validate()
    except ValueError as error:
        raise ConfigError(str(error)) from error
    return config


def train_config(config: DictConfig) -> TrainConfig:
    """The checked :class:`TrainConfig` of an experiment config."""
    try:
        return OmegaConf.to_object(config.train).validate()
    except ValueError as error:
        raise ConfigError(str(error)) from error


def world_config(config: DictConfig) -> WorldConfig:
    """The checked :class:`WorldConfig` of an experiment config."""
    return OmegaConf.to_object(config.world).validate()


def with_fallback(config: DictConfig, name: str | None) -> DictConfig:
    """``config`` with fallback planner ``name``, exactly as the override ``fallback=NAME`` would pick it.

    The same name keeps the config's ``fallback.params``; another name takes
    its ``configs/fallback/NAME.yaml`` (or an installed plugin's defaults).
    ``None`` returns ``config`` unchanged.
    """
    if name is None or name == config.fallback.name:
        return config
    config = copy.deepcopy(config)
    config.fallback = _merge(OmegaConf.structured(PluginChoice), _group_file("fallback", name), f"fallback/{name}.yaml")
    return config


def _plugin_record(kind: str, name: str) -> dict:
    provided = plugin_manager.lookup(kind, name)
    distribution, version = plugin_manager.distribution(provided.plugin)
    return {"name": name, "plugin": provided.plugin, "distribution": distribution, "version": version}


def resolve_plugins(config: DictConfig) -> DictConfig:
    """A copy of ``config`` with every plugin choice complete and recorded.

    Each ``params`` (comm, every reward term, fallback) is checked against its
    plugin's schema and filled with the plugin's defaults, and the
    ``plugins`` section records the plugin, distribution and version each
    name resolved to. Raises ConfigError for a bad option, naming it.
    """
    plugin_manager.require_healthy()
    config = copy.deepcopy(config)
    record = {}
    choices = [("comm", "comm", config.comm), ("fallback", "fallback", config.fallback)]
    choices += [("reward", f"rewards.{label}", choice) for label, choice in config.rewards.items()]
    for kind, where, choice in choices:
        provided = plugin_manager.lookup(kind, str(choice.name))
        values = validate_params(provided.registration.params, choice.params, f"{where}.params")
        choice.params = OmegaConf.create(dataclasses.asdict(values))
        entry = _plugin_record(kind, str(choice.name))
        if kind == "reward":
            record.setdefault("rewards", {})[where.split(".", 1)[1]] = entry
        else:
            record[kind] = entry
    config.plugins = record
    return config


def to_yaml(config: DictConfig) -> str:
    return OmegaConf.to_yaml(config, resolve=True)
