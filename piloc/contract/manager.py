"""Loading plugins and looking up the mechanisms they register.

Every plugin, built-in or third-party, is found through the ``piloc``
entry-point group; there is no second path for the built-ins. After loading,
``check_pending()`` turns a misspelled hook name into an error instead of a
hook that silently never runs.

A plugin that cannot be imported, implements a hook that does not exist, or
raises in a registering hook is *broken*: it is left out, ``piloc plugins``
lists it with its error, and every command that builds an environment or
resolves a config refuses to run with one line naming it
(:func:`require_healthy`), instead of a traceback from inside the plugin.
"""

from __future__ import annotations

import difflib
import functools
from dataclasses import dataclass

import pluggy

from piloc.contract import hookspecs
from piloc.contract.api import PluginError, Registration

ENTRY_POINT_GROUP = "piloc"

# Kind of mechanism -> the hook that registers it.
KINDS = {
    "comm": "piloc_comm_strategies",
    "reward": "piloc_reward_terms",
    "fallback": "piloc_fallback_planners",
}


@dataclass(frozen=True)
class Provided:
    """A registration together with the plugin that offered it."""

    registration: Registration
    plugin: str


#: Plugins that failed to load: plugin name -> what went wrong (one line).
_BROKEN_AT_LOAD: dict[str, str] = {}
#: Plugins whose registering hook failed: (plugin name, kind) -> what went wrong.
_BROKEN_IN_HOOK: dict[tuple[str, str], str] = {}
#: Where each entry-point plugin came from: plugin name -> (distribution, version).
_DISTRIBUTIONS: dict[str, tuple[str, str]] = {}


@functools.lru_cache(maxsize=None)
def plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager, with every installed plugin that loads registered."""
    from importlib import metadata

    _BROKEN_AT_LOAD.clear()
    manager = pluggy.PluginManager(ENTRY_POINT_GROUP)
    manager.add_hookspecs(hookspecs)
    for entry_point in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if manager.get_plugin(entry_point.name) is not None or manager.is_blocked(entry_point.name):
            continue
        try:
            plugin = entry_point.load()
            manager.register(plugin, name=entry_point.name)
        except Exception as error:  # noqa: BLE001 - reported as a broken plugin
            _BROKEN_AT_LOAD[entry_point.name] = f"cannot be loaded ({entry_point.value}): {type(error).__name__}: {error}"
            continue
        if entry_point.dist is not None:
            _DISTRIBUTIONS[entry_point.name] = (entry_point.dist.metadata["Name"], entry_point.dist.version)
    while True:
        try:
            manager.check_pending()
            break
        except pluggy.PluginValidationError as error:
            name = manager.get_name(error.plugin) or str(error.plugin)
            _BROKEN_AT_LOAD[name] = f"implements a hook that does not exist: {error}"
            manager.unregister(error.plugin)
    return manager


def distribution(plugin: str) -> tuple[str, str]:
    """``(distribution, version)`` a plugin was installed from; ``("(not installed)", "")`` otherwise."""
    plugin_manager()
    return _DISTRIBUTIONS.get(plugin, ("(not installed)", ""))


def broken_plugins() -> dict[str, str]:
    """Plugins that failed to load or to register their mechanisms: name -> error."""
    plugin_manager()
    for kind in KINDS:
        registry(kind)
    broken = dict(_BROKEN_AT_LOAD)
    for (plugin, _), error in _BROKEN_IN_HOOK.items():
        broken.setdefault(plugin, error)
    return broken


def require_healthy() -> None:
    """Raise one clear :class:`PluginError` when any installed plugin is broken."""
    broken = broken_plugins()
    if broken:
        name, error = next(iter(broken.items()))
        more = f" (and {len(broken) - 1} more broken)" if len(broken) > 1 else ""
        raise PluginError(f"plugin {name!r} is broken: {error}{more}. Fix or uninstall it; "
                          "`piloc plugins` lists every installed plugin and what is wrong with it")


def call_each(hook_name: str, **kwargs) -> list[tuple[str, object]]:
    """Call every implementation of a hook, keeping who returned what.

    A plugin that raises is reported with its name and the hook.
    """
    manager = plugin_manager()
    results = []
    for implementation in getattr(manager.hook, hook_name).get_hookimpls():
        try:
            result = implementation.function(**{name: kwargs[name] for name in implementation.argnames})
        except Exception as error:  # noqa: BLE001 - re-raised with the plugin's name
            raise PluginError(f"plugin {implementation.plugin_name!r} raised in {hook_name}: {error}") from error
        results.append((implementation.plugin_name, result))
    return results


@functools.lru_cache(maxsize=None)
def registry(kind: str) -> dict[str, Provided]:
    """Every registered mechanism of ``kind`` ("comm", "reward" or "fallback"), by name."""
    if kind not in KINDS:
        raise ValueError(f"unknown plugin kind {kind!r}; known kinds: {', '.join(KINDS)}")
    hook_name = KINDS[kind]
    found: dict[str, Provided] = {}
    manager = plugin_manager()
    for key in [key for key in _BROKEN_IN_HOOK if key[1] == kind]:
        del _BROKEN_IN_HOOK[key]
    for implementation in getattr(manager.hook, hook_name).get_hookimpls():
        plugin = implementation.plugin_name
        try:
            registrations = list(implementation.function() or [])
        except Exception as error:  # noqa: BLE001 - reported as a broken plugin
            _BROKEN_IN_HOOK[(plugin, kind)] = f"raised in {hook_name}: {type(error).__name__}: {error}"
            continue
        wrong = [r for r in registrations if not isinstance(r, Registration)]
        if wrong:
            _BROKEN_IN_HOOK[(plugin, kind)] = (f"returned {type(wrong[0]).__name__} from {hook_name}; expected "
                                               "piloc.contract.api.Registration objects")
            continue
        for registration in registrations:
            if registration.name in found:
                raise PluginError(
                    f"{kind} {registration.name!r} is registered by both {found[registration.name].plugin!r} "
                    f"and {plugin!r}"
                )
            found[registration.name] = Provided(registration, plugin)
    return found


def lookup(kind: str, name: str) -> Provided:
    """The registration of ``name``, or an error listing what is installed."""
    available = registry(kind)
    if name not in available:
        close = difflib.get_close_matches(name, available, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"no {kind} plugin named {name!r}.{hint} Installed: {', '.join(sorted(available)) or 'none'}"
        )
    return available[name]


def build(kind: str, name: str, params, context):
    """Build the object of the named mechanism with validated parameters."""
    from piloc.validation import validate_params

    provided = lookup(kind, name)
    values = validate_params(provided.registration.params, params, f"{kind}.params")
    try:
        return provided.registration.build(values, context)
    except ValueError as error:
        # A builder rejecting a parameter value is a config error, not a plugin failure.
        from piloc.validation import ConfigError

        raise ConfigError(f"{kind} {name!r} (plugin {provided.plugin!r}): {error}") from error
    except Exception as error:  # noqa: BLE001 - re-raised with the plugin's name
        raise PluginError(
            f"plugin {provided.plugin!r} raised while building {kind} {name!r} "
            f"({KINDS[kind]}): {error}"
        ) from error


def describe_plugins() -> list[dict]:
    """One record per plugin, loaded or broken: name, distribution, version, hooks, what it registers
    (name and description of each mechanism, by kind) and, for a broken one, its error."""
    manager = plugin_manager()
    provided = {kind: registry(kind) for kind in KINDS}
    broken = broken_plugins()
    records = []
    names = {name for name, _ in manager.list_name_plugin()} | set(broken)
    for name in sorted(names):
        plugin = manager.get_plugin(name)
        hooks = sorted(caller.name for caller in manager.get_hookcallers(plugin) or []) if plugin is not None else []
        offers = {
            kind: [{"name": reg_name, "description": item.registration.description}
                   for reg_name, item in sorted(items.items()) if item.plugin == name]
            for kind, items in provided.items()
        }
        dist, version = distribution(name)
        records.append({
            "plugin": name, "distribution": dist, "version": version, "hooks": hooks,
            "provides": {kind: entries for kind, entries in offers.items() if entries},
            "broken": broken.get(name),
        })
    return records
