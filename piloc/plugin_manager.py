"""Loading plugins and looking up the mechanisms they register.

Every plugin, built-in or third-party, is found through the ``piloc``
entry-point group; there is no second path for the built-ins. After loading,
``check_pending()`` turns a misspelled hook name into an error instead of a
hook that silently never runs.
"""

from __future__ import annotations

import difflib
import functools
from dataclasses import dataclass

import pluggy

from piloc import hookspecs
from piloc.plugin_api import PluginError, Registration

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


@functools.lru_cache(maxsize=None)
def plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager, with every installed plugin loaded."""
    manager = pluggy.PluginManager(ENTRY_POINT_GROUP)
    manager.add_hookspecs(hookspecs)
    manager.load_setuptools_entrypoints(ENTRY_POINT_GROUP)
    try:
        manager.check_pending()
    except pluggy.PluginValidationError as error:
        raise PluginError(f"a piloc plugin implements a hook that does not exist: {error}") from error
    return manager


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
    for plugin, registrations in call_each(hook_name):
        for registration in registrations or []:
            if not isinstance(registration, Registration):
                raise PluginError(
                    f"plugin {plugin!r} returned {type(registration).__name__} from {hook_name}; "
                    "expected piloc.plugin_api.Registration objects"
                )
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
    from piloc.config import validate_params

    provided = lookup(kind, name)
    values = validate_params(provided.registration.params, params, f"{kind}.params")
    try:
        return provided.registration.build(values, context)
    except ValueError as error:
        # A builder rejecting a parameter value is a config error, not a plugin failure.
        from piloc.config import ConfigError

        raise ConfigError(f"{kind} {name!r} (plugin {provided.plugin!r}): {error}") from error
    except Exception as error:  # noqa: BLE001 - re-raised with the plugin's name
        raise PluginError(
            f"plugin {provided.plugin!r} raised while building {kind} {name!r} "
            f"({KINDS[kind]}): {error}"
        ) from error


def describe_plugins() -> list[dict]:
    """One record per loaded plugin: name, distribution, version, hooks and what it registers."""
    manager = plugin_manager()
    distributions = {id(plugin): dist for plugin, dist in manager.list_plugin_distinfo()}
    provided = {kind: registry(kind) for kind in KINDS}
    records = []
    for name, plugin in sorted(manager.list_name_plugin(), key=lambda item: item[0]):
        dist = distributions.get(id(plugin))
        hooks = sorted(caller.name for caller in manager.get_hookcallers(plugin) or [])
        offers = {
            kind: sorted(reg_name for reg_name, item in items.items() if item.plugin == name)
            for kind, items in provided.items()
        }
        records.append(
            {
                "plugin": name,
                "distribution": dist.project_name if dist else "(not installed)",
                "version": dist.version if dist else "",
                "hooks": hooks,
                "provides": {kind: names for kind, names in offers.items() if names},
            }
        )
    return records
