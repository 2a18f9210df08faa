"""Checks of everything a plugin's object returns in the step loop.

Each check takes the value, what it must be, and the plugin's name and
hook, and raises :class:`~piloc.contract.api.PluginError` naming all three
when the value is wrong: a wrong shape or dtype, a value out of range, a
NaN. A check costs a few attribute reads and one reduction, cheap next to a
step; it turns a plugin's bug into an error on the first step, in the
plugin's own words, instead of a torch or Taichi message later.
"""

from __future__ import annotations

import torch

from piloc.contract.api import PluginError


def _describe(value) -> str:
    if isinstance(value, torch.Tensor):
        return f"{value.dtype} {tuple(value.shape)}"
    return type(value).__name__


def _fail(owner: str, hook: str, wanted: str, value, detail: str = "") -> None:
    got = f"got {_describe(value)}" + (f" {detail}" if detail else "")
    raise PluginError(f"{owner}: {hook}() must return {wanted}, {got}")


def links(value, shape: tuple[int, ...], owner: str) -> torch.Tensor:
    """A comm strategy's links: uint8 ``shape`` ([B, U, U]), returned contiguous."""
    if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape or value.dtype != torch.uint8:
        _fail(owner, "links", f"uint8 of shape {shape}", value)
    return value.contiguous()


def cost(value, batch: int, owner: str) -> tuple[torch.Tensor, torch.Tensor]:
    """A comm strategy's cost: two float32 [B] tensors (messages, bytes), finite and >= 0."""
    wanted = f"(messages, bytes), two float32 tensors of shape ({batch},), finite and >= 0"
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        _fail(owner, "cost", wanted, value)
    for part, name in zip(value, ("messages", "bytes")):
        if not isinstance(part, torch.Tensor) or tuple(part.shape) != (batch,) or part.dtype != torch.float32:
            _fail(owner, "cost", wanted, part, f"for {name}")
        if not bool(torch.isfinite(part).all()) or bool((part < 0).any()):
            _fail(owner, "cost", wanted, part, f"for {name}, with values such as {part.min().item()}")
    return value[0], value[1]


def actions(value, shape: tuple[int, int], owner: str) -> torch.Tensor:
    """A planner's override: an integer [B, U] tensor in 0..3, returned as contiguous int32."""
    wanted = f"an integer tensor of shape {shape} with actions in 0..3"
    if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape:
        _fail(owner, "override", wanted, value)
    if value.dtype.is_floating_point or value.dtype.is_complex or value.dtype == torch.bool:
        _fail(owner, "override", wanted, value)
    lowest, highest = torch.aminmax(value)
    if int(lowest) < 0 or int(highest) > 3:
        bad = int(lowest) if int(lowest) < 0 else int(highest)
        _fail(owner, "override", wanted, value, f"holding {bad}")
    return value.to(torch.int32).contiguous()


def active(value, shape: tuple[int, int], owner: str) -> torch.Tensor:
    """A planner's active(): bool [B, U]."""
    if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape or value.dtype != torch.bool:
        _fail(owner, "active", f"bool of shape {shape}", value)
    return value


def reward(value, shape: tuple[int, int], owner: str) -> torch.Tensor:
    """A reward term's value: float32 [B, U], finite."""
    wanted = f"float32 of shape {shape}, finite"
    if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape or value.dtype != torch.float32:
        _fail(owner, "__call__", wanted, value)
    if not bool(torch.isfinite(value).all()):
        _fail(owner, "__call__", wanted, value, "holding NaN or infinite values")
    return value
