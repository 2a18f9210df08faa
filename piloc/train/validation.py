"""Validation during training: SPEC's protocol on a fixed set of training-split scenarios.

Every ``train.validate_every`` updates the trainer plays
``train.validation_scenarios`` episodes with the current actor, on scenarios
drawn from the **train** split with ``train.validation_seed`` (the same
scenarios each time, never the test split), ``world.max_steps`` steps at
most, and records SR, AS and ANTO. The run keeps the policy with the best
validation result so far as ``policy-best.pt`` beside the latest
``policy.pt`` (best = higher SR, then lower AS).

Validation plays in its own environments with its own seeded sampler, so it
changes nothing in training: a run with validation trains the same weights
as one without.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.eval.config import draw_scenarios
from piloc.eval.metrics import EpisodeRecords, compute_metrics


@dataclass
class ValidationResult:
    """One validation: success rate, average steps (failures count ``max_steps``), targets found."""

    success_rate: float
    average_steps: float
    targets_found: float
    seconds: float

    def better_than(self, other: "ValidationResult | None") -> bool:
        """Higher SR wins; at equal SR, fewer average steps."""
        if other is None:
            return True
        return (self.success_rate, -self.average_steps) > (other.success_rate, -other.average_steps)

    def to_dict(self) -> dict:
        return {"success_rate": self.success_rate, "average_steps": self.average_steps,
                "targets_found": self.targets_found, "seconds": self.seconds}


class ModelPolicy:
    """The actor of a model in training, behind the evaluator's policy protocol (sampled actions).

    Args:
        model: the trainer's actor-critic (read at every :meth:`act`).
        seed: seeds the action sampler; reset at every :meth:`reset` of a
            validation so each validation samples the same way.
        autocast: a context manager factory for the forward pass (precision).
    """

    name = "training actor"

    def __init__(self, model, seed: int, autocast):
        self.model, self.seed, self.autocast = model, seed, autocast
        self.generator = torch.Generator().manual_seed(seed)

    def reset(self, env, mask) -> None:
        pass

    def act(self, observation, env) -> torch.Tensor:
        grid = observation["grid"]
        with torch.no_grad(), self.autocast():
            logits = self.model.logits(grid, observation.get("pheromone"), observation.get("goal_hint"))
        # Drawn on the CPU (the generator's device), handed back where the simulator runs.
        probabilities = torch.softmax(logits.float().cpu(), dim=-1).reshape(-1, logits.shape[-1])
        actions = torch.multinomial(probabilities, 1, generator=self.generator).reshape(logits.shape[:-1])
        return actions.to(grid.device)


class Validator:
    """Plays the validation scenarios (module doc) in one batch of frozen-at-end environments.

    Args:
        env: a ``PilocEnv`` on the train split with ``autoreset=False`` and
            ``batch_size == scenarios``.
        scenarios: how many scenarios.
        seed: the seed of their draw.
        max_steps: the episode limit (``world.max_steps``, SPEC's 250).
    """

    def __init__(self, env, scenarios: int, seed: int, max_steps: int):
        if env.batch_size != scenarios:
            raise ValueError(f"the validation env has {env.batch_size} environments, not {scenarios}")
        self.env, self.seed, self.max_steps = env, seed, max_steps
        self.map_ids, self.env_seeds = draw_scenarios(seed, scenarios, env.sim.n_maps)

    def run(self, policy) -> ValidationResult:
        """Play the scenarios with ``policy`` (a :class:`ModelPolicy`, or any evaluator policy)."""
        from time import perf_counter

        from piloc.eval.runner import play_batch

        started = perf_counter()
        self.env.config.max_steps = self.max_steps
        model = getattr(policy, "model", None)
        if model is not None:
            policy.generator.manual_seed(policy.seed)
            was_training = model.training
            model.eval()
        try:
            episodes = play_batch(self.env, policy, self.map_ids, self.env_seeds)
        finally:
            if model is not None:
                model.train(was_training)
        records = EpisodeRecords(episodes["success"], episodes["steps"], episodes["targets_found"],
                                 episodes["messages"], episodes["bytes"])
        metrics = compute_metrics(records, self.max_steps, 0.95, 1, 0, self.env.config.n_targets)
        return ValidationResult(float(metrics["SR"].value), float(metrics["AS"].value),
                                float(metrics["ANTO"].value), perf_counter() - started)

