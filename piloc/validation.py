"""Checking values against dataclass schemas: the one validator of configs and plugin parameters.

Every section of an experiment config and every plugin's parameters is a
dataclass; :func:`validate_params` checks a mapping against one, and a
mistake is a :class:`ConfigError` that names the key, says what is wrong
and, for a misspelled key, suggests the closest valid one.
"""

from __future__ import annotations

import dataclasses
import difflib

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ValidationError


class ConfigError(ValueError):
    """A config file, override or plugin parameter is wrong; the message names the key."""


def validate_params(params_schema: type, values, where: str):
    """Check plugin parameters against the plugin's dataclass; return an instance.

    Raises ConfigError naming ``where.key`` for unknown keys (with the closest
    valid key) and wrong types.
    """
    if isinstance(values, (DictConfig, ListConfig)):
        values = OmegaConf.to_container(values, resolve=True)
    values = dict(values or {})
    known = [f.name for f in dataclasses.fields(params_schema)]
    for key in values:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            allowed = ", ".join(known) or "none"
            raise ConfigError(f"{where}: unknown key {key!r}{hint} (allowed: {allowed})")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(params_schema), values)
    except ValidationError as error:
        raise ConfigError(f"{where}.{error.full_key}: {error.msg.splitlines()[0]}") from error
    return OmegaConf.to_object(merged)




# ------------------------------------------------------------------ field rules
def allowed(low=None, high=None, *, low_open: bool = False, high_open: bool = False, choices=None,
            each: bool = False) -> dict:
    """The ``metadata`` of a dataclass field that :func:`check_fields` enforces.

    Args:
        low: the lowest allowed value (``None``: unbounded).
        high: the highest allowed value (``None``: unbounded).
        low_open: exclude ``low`` itself.
        high_open: exclude ``high`` itself.
        choices: the allowed values, when the field is one of a few.
        each: the field is a sequence (at least one entry); the rule holds for every entry.
    """
    return {"allowed": {"low": low, "high": high, "low_open": low_open, "high_open": high_open,
                        "choices": None if choices is None else tuple(choices), "each": each}}


def _kind(annotation) -> type | None:
    """The scalar type a field's annotation names: bool, int, float or str (None: anything)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    for name, kind in (("bool", bool), ("int", int), ("float", float), ("str", str)):
        if text.startswith(name) or f"[{name}" in text or text.startswith(f"Optional[{name}"):
            return kind
    return None


def _describe(rule: dict) -> str:
    if rule["choices"] is not None:
        return ", ".join(map(str, rule["choices"]))
    low, high = rule["low"], rule["high"]
    if low is not None and high is not None and not rule["low_open"]:
        return f"{low} or more and less than {high}" if rule["high_open"] else f"{low} to {high}"
    if low is not None:
        text = f"greater than {low}" if rule["low_open"] else f"{low} or more"
        if high is not None:
            text += f" and {'less than' if rule['high_open'] else 'at most'} {high}"
        return text
    if high is not None:
        return f"less than {high}" if rule["high_open"] else f"at most {high}"
    return "any value"


def _check_value(value, kind, rule, key: str) -> None:
    optional = value is None
    if optional:
        return
    if kind is bool and not isinstance(value, bool):
        raise ConfigError(f"{key}={value!r} must be true or false")
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}={value!r} must be a number ({kind.__name__})")
        if kind is int and int(value) != value:
            raise ConfigError(f"{key}={value!r} must be an integer")
        if value != value:
            raise ConfigError(f"{key}=nan is out of range; allowed is {_describe(rule) if rule else 'a number'}")
    if kind is str and not isinstance(value, str):
        raise ConfigError(f"{key}={value!r} must be a string")
    if rule is None:
        return
    if rule["choices"] is not None and value not in rule["choices"]:
        raise ConfigError(f"{key}={value!r} is not known; allowed: {_describe(rule)}")
    low, high = rule["low"], rule["high"]
    too_low = low is not None and (value <= low if rule["low_open"] else value < low)
    too_high = high is not None and (value >= high if rule["high_open"] else value > high)
    if too_low or too_high:
        raise ConfigError(f"{key}={value!r} is out of range; allowed is {_describe(rule)}")


def check_fields(instance, section: str) -> None:
    """Check every field of a dataclass instance against its type and its :func:`allowed` rule.

    Raises:
        ConfigError: naming ``section.field``, the value and what is allowed.
    """
    for item in dataclasses.fields(instance):
        value = getattr(instance, item.name)
        key = f"{section}.{item.name}"
        rule = item.metadata.get("allowed")
        if dataclasses.is_dataclass(value):
            continue  # nested sections check themselves
        kind = _kind(item.type)
        if rule is not None and rule["each"]:
            entries = tuple(value) if isinstance(value, (list, tuple)) else None
            if not entries:
                raise ConfigError(f"{key}={value!r} must list one or more values, each {_describe(rule)}")
            for index, entry in enumerate(entries):
                _check_value(entry, int if "int" in str(item.type) else float, rule, f"{key}[{index}]")
            continue
        _check_value(value, kind, rule, key)
