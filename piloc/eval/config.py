"""Evaluation settings (:class:`EvalConfig`) and the scenario draw.

The settings live in an experiment config's free ``eval`` section
(``eval.scenarios=50`` on a command line); :func:`eval_config` checks them
against :class:`EvalConfig`, so a misspelled key is an error that suggests
the right one.

Scenario draw (SPEC "Evaluation protocol": 250 test scenarios from a fixed
seed). Scenario ``k`` of seed ``s`` over a pool of ``M`` maps is:

* map ``order[k]``, where ``order`` is
  ``numpy.random.default_rng([s, SCENARIO_STREAM]).permutation(M)``
  (a fresh permutation of the pool is appended after every ``M`` scenarios,
  so more scenarios than maps repeat maps only after using each once);
* environment seed ``piloc.sim.hashing.env_seed(s, k)`` (the counter hash),
  which places the agents and targets and drives the targets' walks.

The draw depends only on ``(s, k, M)``: the first ``K`` scenarios of a
250-scenario evaluation are the ``K`` scenarios of a ``K``-scenario one,
and the batch size never changes which episode a scenario is.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Optional

import numpy as np

from piloc.sim import hashing
from piloc.train.config import DEVICES
from piloc.validation import ConfigError, allowed, check_fields

#: Second key of the map permutation's generator, so it is a stream of its own.
SCENARIO_STREAM = 0x5CE7A210


@dataclass
class EvalConfig:
    """How one evaluation runs (SPEC "Evaluation protocol" defaults).

    The protocol fixes the world's agents, targets and step limit: these
    fields replace ``world.n_agents``, ``world.n_targets`` and
    ``world.max_steps`` of the experiment config for the evaluation.
    """

    #: Number of scenarios (episodes), each a test map with its own environment seed.
    scenarios: int = field(default=250, metadata=allowed(1))
    #: Seed of the scenario draw (which maps, which env seeds; module doc). Fixed
    #: so every method sees the same scenarios; vary it for independent repeats.
    seed: int = field(default=0, metadata=allowed(0, 2**63, high_open=True))
    #: Agents per scenario (replaces world.n_agents).
    n_agents: int = field(default=2, metadata=allowed(1))
    #: Targets per scenario (replaces world.n_targets).
    n_targets: int = field(default=6, metadata=allowed(1))
    #: Step limit (replaces world.max_steps); a failed episode counts this many steps in AS.
    max_steps: int = field(default=250, metadata=allowed(1))
    #: Map split the scenarios come from (replaces maps.eval_split; "test" or "train").
    split: str = field(default="test", metadata=allowed(choices=("test", "train")))
    #: Fallback planner during evaluation: "none", "hybrid", "late-frontier" or any installed planner,
    #: chosen exactly as the override ``fallback=NAME`` would (its configs/fallback file,
    #: or the experiment's fallback.params when it is the experiment's planner); null
    #: (the default) keeps the experiment's own fallback.
    fallback: Optional[str] = None
    #: Environments stepped together; None runs all scenarios in one batch.
    batch_size: Optional[int] = field(default=None, metadata=allowed(1))
    #: Level of every confidence interval.
    confidence: float = field(default=0.95, metadata=allowed(0.0, 1.0, low_open=True, high_open=True))
    #: Resamples of the bootstrap interval of SV (percentile bootstrap).
    bootstrap_samples: int = field(default=2000, metadata=allowed(1))
    #: Seed of the bootstrap resampling (results are reproducible).
    bootstrap_seed: int = field(default=0, metadata=allowed(0))
    #: Checkpoint policies act greedily (argmax) when true; by default they sample
    #: from the actor's distribution, as the paper's actor does (seeded, so reproducible).
    deterministic: bool = False
    #: Torch device of checkpoint policies' networks: "cpu" or "cuda" (an NVIDIA GPU).
    #: The simulator runs where world.backend says (piloc.train.device).
    device: str = field(default="cpu", metadata=allowed(choices=DEVICES))
    #: Taichi CPU threads; None uses every core (set per worker by the experiment runner).
    threads: Optional[int] = field(default=None, metadata=allowed(1))

    def validate(self) -> "EvalConfig":
        """Raise :class:`~piloc.validation.ConfigError` naming the first field outside its allowed range."""
        check_fields(self, "eval")
        if self.fallback is not None and (not isinstance(self.fallback, str) or not self.fallback):
            raise ConfigError(f"eval.fallback={self.fallback!r} must name a planner ('none', 'hybrid', 'late-frontier'), "
                              "or be null for the experiment's own")
        return self

    @property
    def batch(self) -> int:
        """The batch size actually used: ``batch_size``, at most ``scenarios``."""
        return min(self.batch_size or self.scenarios, self.scenarios)

    def to_dict(self) -> dict:
        return asdict(self)


def eval_config(config=None, **overrides) -> EvalConfig:
    """The checked :class:`EvalConfig` of an experiment config's ``eval`` section.

    Args:
        config: an experiment config (``piloc.config.load_config``), or None
            for the defaults.
        overrides: field values that win over the config's; ``None`` values
            are ignored (handy for optional command-line flags).
    Raises:
        piloc.config.ConfigError for unknown keys or wrong types,
        ValueError for values out of range.
    """
    from omegaconf import OmegaConf

    from piloc.validation import validate_params

    values = {}
    if config is not None and config.get("eval") is not None:
        values = OmegaConf.to_container(config.eval, resolve=True)
    values.update({key: value for key, value in overrides.items() if value is not None})
    if isinstance(values.get("confidence"), int) and not isinstance(values.get("confidence"), bool):
        values["confidence"] = float(values["confidence"])
    return validate_params(EvalConfig, values, "eval").validate()


#: The world settings an evaluation replaces with its own (EvalConfig's docstring), by the eval key that does.
REPLACED_WORLD_SETTINGS = {"world.n_agents": "n_agents", "world.n_targets": "n_targets",
                           "world.max_steps": "max_steps"}


def override_key(item: str) -> str:
    """The dotted key of a command-line override: ``"+world.n_targets=3"`` -> ``"world.n_targets"``."""
    return item.partition("=")[0].lstrip("+~")


def refuse_replaced_overrides(dotted: list[str], replaced: dict[str, str]) -> None:
    """Refuse ``key=value`` overrides that a command would silently replace with values of its own.

    Args:
        dotted: the overrides as given on the command line (``+key=``/``~key`` forms too).
        replaced: key -> why it has no effect and what to give instead, e.g.
            ``{"world.max_steps": "the protocol's eval.max_steps replaces it; give --max-steps N instead"}``.
    Raises:
        ValueError naming the override, the reason and the setting to use.
    """
    for item in dotted:
        key = override_key(item)
        if key in replaced:
            raise ValueError(f"{item!r} has no effect here: {replaced[key]}")


def field_names() -> list[str]:
    return [f.name for f in fields(EvalConfig)]


def draw_scenarios(seed: int, scenarios: int, n_maps: int) -> tuple[np.ndarray, np.ndarray]:
    """The scenario draw of the module doc.

    Returns:
        ``(map_ids int64 [scenarios], env_seeds int64 [scenarios])``, seeds
        in ``0..2**32-1`` as ``PilocEnv.reset(seed=...)`` takes them.
    """
    if n_maps < 1:
        raise ValueError("the evaluation split has no maps")
    generator = np.random.default_rng([int(seed), SCENARIO_STREAM])
    rounds = math.ceil(scenarios / n_maps)
    order = np.concatenate([generator.permutation(n_maps) for _ in range(rounds)])[:scenarios]
    env_seeds = np.array([hashing.env_seed(int(seed), k) for k in range(scenarios)], dtype=np.int64)
    return order.astype(np.int64), env_seeds
