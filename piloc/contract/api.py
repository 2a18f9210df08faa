"""What a plugin returns from its hooks, and what those objects must do.

A :class:`Registration` names one mechanism, the dataclass of its
parameters and a builder. The builder is called once per environment with
the validated parameters and a :class:`BuildContext`; the object it returns
is used batched, once per step, for all environments at once.

Shapes use ``B`` environments, ``U`` agents, ``N`` the map side.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from piloc.sim.config import WorldConfig
from piloc.sim.reward import FUSED_KINDS, FusedTerm

__all__ = ["Registration", "BuildContext", "TrainContext", "EpisodeBatch", "CommStrategy", "RewardTerm",
           "FusedTerm", "FUSED_KINDS", "FallbackPlanner", "PluginError"]


@dataclass(frozen=True)
class Registration:
    """One named mechanism offered by a plugin.

    Attributes:
        name: the name configs use to pick it (``comm.name: range``).
        build: ``build(params, context) -> object``.
        params: a dataclass of its parameters with defaults; config values
            are validated against it (unknown keys and wrong types are errors).
        description: one line for ``piloc plugins``.
    """

    name: str
    build: Callable[[Any, "BuildContext"], Any]
    params: type = dataclasses.make_dataclass("NoParams", [])
    description: str = ""


@dataclass(frozen=True)
class BuildContext:
    """What a builder may read about the environment it serves.

    Attributes:
        world: the world settings.
        batch_size: ``B``.
        device: torch device of every state tensor.
        sim: the :class:`~piloc.sim.simulator.Simulator`; its tensors
            (``positions``, ``known``, ``last_seen``, ``pool``, ``env_info``
            ...) are live, read them in the batched methods and never write.
    """

    world: WorldConfig
    batch_size: int
    device: str
    sim: Any


@dataclass(frozen=True)
class TrainContext:
    """What a trainer's observers are told when the trainer is built."""

    run_dir: str
    config: Any


@dataclass
class EpisodeBatch:
    """The episodes that ended in one step (``D`` of them).

    Attributes:
        env_ids: int64 [D], which environments.
        episode_return: float32 [D, U].
        episode_length: int32 [D].
        targets_found: int32 [D].
        success: bool [D], every target found.
        messages: float32 [D], map messages exchanged during the episode.
        bytes: float32 [D], bytes those messages carried.
    """

    env_ids: torch.Tensor
    episode_return: torch.Tensor
    episode_length: torch.Tensor
    targets_found: torch.Tensor
    success: torch.Tensor
    messages: torch.Tensor
    bytes: torch.Tensor


class CommStrategy:
    """Decides which agents exchange maps this step.

    Subclasses implement :meth:`links`. The engine merges maps along the
    links (SPEC "Communication"), counts one message per nonzero link and
    charges :attr:`message_bytes` for each, unless :meth:`cost` is overridden.
    """

    #: Bytes one map message carries; default set by :meth:`bind`: a full
    #: obstacle map (1 byte a cell) plus last-seen steps (4 bytes a cell).
    message_bytes: int = 0

    #: Set to a range ``c`` when :meth:`links` is exactly the single-hop range
    #: graph (agents i != j linked when their distance is at most ``c`` cells).
    #: The engine then builds those links inside its step kernel, in the same
    #: task as the moves and sensing, and does not call :meth:`links`; the
    #: result is the same. None (the default): :meth:`links` is called.
    range_links: float | None = None

    def bind(self, context: BuildContext) -> None:
        """Called once by the engine before the first step."""
        if not self.message_bytes:
            self.message_bytes = 5 * context.world.map_size**2

    def links(self, positions: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """Which links carry a message now.

        Args:
            positions: int32 [B, U, 2] agent cells after this step's moves.
            step: int32 [B] step count of each environment (0 at reset).
        Returns:
            uint8 [B, U, U]; ``[b, i, j]`` nonzero means agent i receives
            agent j's pre-exchange maps. The diagonal is ignored.
        """
        raise NotImplementedError

    @property
    def counts_links(self) -> bool:
        """True when :meth:`cost` is this class's own (one message per link, :attr:`message_bytes` each):
        the engine then takes the count from its step kernel and does not call :meth:`cost`."""
        return type(self).cost is CommStrategy.cost

    def cost(self, links: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Messages and bytes per environment for ``links``: float32 [B] each, finite and >= 0."""
        eye = torch.eye(links.shape[1], dtype=torch.bool, device=links.device)
        messages = (links != 0).masked_fill(eye, False).sum(dim=(1, 2)).to(torch.float32)
        return messages, messages * float(self.message_bytes)


class RewardTerm:
    """One term of the reward: computed in torch (:meth:`__call__`) or by the engine (:attr:`fused`).

    A term that is one of the paper's kinds (:data:`FUSED_KINDS`) declares
    it in :attr:`fused` and implements nothing else: the engine computes it
    inside its step kernel, for built-in and third-party terms alike. Any
    other term implements :meth:`__call__`.
    """

    #: A :class:`FusedTerm` when the engine computes this term itself; None: :meth:`__call__` does.
    fused: FusedTerm | None = None

    def reset(self, mask: torch.Tensor) -> None:
        """Called when the masked environments (uint8 [B], nonzero = restarted) begin an episode,
        after the reset's sensing and before its first step; a term that keeps per-episode
        state clears it here. The default does nothing."""

    def __call__(self, quantities: dict[str, torch.Tensor]) -> torch.Tensor:
        """The term's value for every agent after a step, before its config weight.

        Args:
            quantities: what the step measured (see
                :meth:`piloc.sim.simulator.Simulator.quantities`): ``collided``,
                ``newly_revealed``, ``found_by_agent`` int32 [B, U];
                ``reexplore_sum``, ``pheromone_sum``, ``pheromone_sum_before``
                float32 [B, U]; ``positions`` and ``positions_before`` int32
                [B, U, 2], each agent's cell after and before this step's move.
        Returns:
            float32 [B, U], finite.
        """
        raise NotImplementedError(f"{type(self).__name__} declares no fused term and implements no __call__")


class FallbackPlanner:
    """May take over agents from the policy. Subclasses implement :meth:`override` and :meth:`active`.

    The simulator's ``history`` int32 [B, U, H, 2] (``BuildContext.sim``)
    holds each agent's last H cells, newest first; right after a reset all H
    entries are the agent's start cell (it has not moved yet).
    """

    def reset(self, mask: torch.Tensor) -> None:
        """Forget any plan in the environments whose episode restarted (uint8 [B])."""

    def override(self, actions: torch.Tensor) -> torch.Tensor:
        """The actions to execute this step.

        Args:
            actions: int32 [B, U], what the policy chose.
        Returns:
            an integer tensor [B, U] (int32 preferred) of actions in 0..3, the
            policy's where it stays in charge.
        """
        raise NotImplementedError

    def active(self) -> torch.Tensor:
        """bool [B, U]: which agents followed the planner at the last step."""
        raise NotImplementedError


class PluginError(RuntimeError):
    """A plugin failed or broke its contract; the message names the plugin and the hook."""
