"""Running SPEC's evaluation protocol batched: :func:`evaluate` and its :class:`EvalResult`.

One evaluation plays ``scenarios`` episodes (module doc of
:mod:`piloc.eval.config` for which ones), ``batch`` environments at a time
with ``autoreset=False``: every environment freezes at its own end
(success or the step limit), and the batch is done when all are. The last
batch is padded with repeats of its first scenario whose episodes are
dropped, so one env (and one compiled kernel set) serves every batch.

Per episode it records the scenario, map, env seed, success, steps,
targets found, messages and bytes exchanged, the mean return over agents and
how many agent-steps the fallback planner drove; the metrics of
:mod:`piloc.eval.metrics` are computed from those records.
"""

from __future__ import annotations

import copy
import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from piloc.eval.config import EvalConfig, draw_scenarios
from piloc.eval.metrics import (
    METRICS,
    EpisodeRecords,
    Estimate,
    compute_metrics,
    format_estimate,
)

#: Per-episode columns, in CSV order.
EPISODE_COLUMNS = ("scenario", "map_id", "map_name", "env_seed", "success", "steps", "targets_found",
                   "messages", "bytes", "mean_return", "fallback_steps", "agent_steps")
_INTEGER_COLUMNS = ("scenario", "map_id", "env_seed", "steps", "targets_found", "fallback_steps", "agent_steps")
_FLOAT_COLUMNS = ("messages", "bytes", "mean_return")


@dataclass
class EvalResult:
    """The outcome of one evaluation.

    Attributes:
        experiment: the experiment config's name.
        policy: the policy's name.
        eval: the :class:`EvalConfig` fields used.
        config: the whole experiment config as evaluated (world settings replaced).
        episodes: per-episode columns (:data:`EPISODE_COLUMNS`), lists of
            length ``scenarios`` in scenario order.
        metrics: :data:`~piloc.eval.metrics.METRICS` name -> :class:`Estimate`.
        fallback_share: fraction of agent-steps driven by the fallback planner.
        wall_time_s: seconds the evaluation took (building the env included).
    """

    experiment: str
    policy: str
    eval: dict
    config: dict
    episodes: dict[str, list]
    metrics: dict[str, Estimate]
    fallback_share: float
    wall_time_s: float = 0.0
    labels: dict = field(default_factory=dict)

    # ------------------------------------------------------------ accessors
    @property
    def env_seeds(self) -> list[int]:
        """The environment seed of every scenario (``PilocEnv.reset(seed=...)``)."""
        return list(self.episodes["env_seed"])

    @property
    def map_ids(self) -> list[int]:
        """The map of every scenario: an index into the evaluation split."""
        return list(self.episodes["map_id"])

    @property
    def map_names(self) -> list[str]:
        return list(self.episodes["map_name"])

    def records(self) -> EpisodeRecords:
        e = self.episodes
        return EpisodeRecords(e["success"], e["steps"], e["targets_found"], e["messages"], e["bytes"])

    def __getitem__(self, metric: str) -> Estimate:
        return self.metrics[metric]

    # -------------------------------------------------------------- output
    def table(self) -> str:
        """A terminal table of every metric with its interval."""
        level = round(100 * self.eval["confidence"])
        fallback = self.eval["fallback"]
        lines = [
            f"{self.experiment} / {self.policy}: {len(self.episodes['success'])} scenarios "
            f"(seed {self.eval['seed']}, split {self.eval['split']}, {self.eval['n_agents']} agents, "
            f"{self.eval['n_targets']} targets, max {self.eval['max_steps']} steps, fallback {fallback})",
            f"{'metric':<10} {'value':>12} {f'{level}% interval':>24}  interval method",
        ]
        for name in METRICS:
            estimate = self.metrics[name]
            text = format_estimate(name, estimate, interval=False)
            bounds = format_estimate(name, estimate).partition(" ")[2] or "-"
            lines.append(f"{name:<10} {text:>12} {bounds:>24}  {estimate.method}")
        lines.append(f"{'fallback':<10} {100 * self.fallback_share:>11.1f}% {'of agent-steps':>24}")
        lines.append(f"wall time {self.wall_time_s:.1f} s")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "experiment": self.experiment, "policy": self.policy, "eval": self.eval, "labels": self.labels,
            "metrics": {name: estimate.to_dict() for name, estimate in self.metrics.items()},
            "fallback_share": self.fallback_share, "wall_time_s": self.wall_time_s,
            "env_seeds": self.env_seeds, "map_ids": self.map_ids, "map_names": self.map_names,
            "episodes": self.episodes, "config": self.config,
        }

    @classmethod
    def from_dict(cls, values: dict) -> "EvalResult":
        return cls(
            experiment=values["experiment"], policy=values["policy"], eval=values["eval"],
            config=values.get("config", {}), episodes=values["episodes"],
            metrics={name: Estimate.from_dict(v) for name, v in values["metrics"].items()},
            fallback_share=float(values["fallback_share"]), wall_time_s=float(values.get("wall_time_s", 0.0)),
            labels=dict(values.get("labels", {})),
        )

    def to_json(self, path) -> Path:
        """Write :meth:`to_dict` as JSON (metrics, seeds, map ids, per-episode columns, config)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n")
        return path

    @classmethod
    def from_json(cls, path) -> "EvalResult":
        return cls.from_dict(json.loads(Path(path).read_text()))

    def to_csv(self, path) -> Path:
        """Write one row per episode with the columns of :data:`EPISODE_COLUMNS`."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(EPISODE_COLUMNS)
            for row in zip(*(self.episodes[column] for column in EPISODE_COLUMNS)):
                writer.writerow([int(v) if isinstance(v, bool) else v for v in row])
        return path


def read_episodes_csv(path) -> dict[str, list]:
    """The per-episode columns of a CSV written by :meth:`EvalResult.to_csv`."""
    with Path(path).open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    columns = {}
    for column in EPISODE_COLUMNS:
        values = [row[column] for row in rows]
        if column in _INTEGER_COLUMNS:
            values = [int(v) for v in values]
        elif column in _FLOAT_COLUMNS:
            values = [float(v) for v in values]
        elif column == "success":
            values = [v == "1" for v in values]
        columns[column] = values
    return columns


def evaluation_config(config: DictConfig, eval_cfg: EvalConfig) -> DictConfig:
    """A copy of ``config`` with the protocol's world settings and split of ``eval_cfg``."""
    from piloc.config import with_fallback

    config = with_fallback(copy.deepcopy(config), eval_cfg.fallback)
    config.world.n_agents = eval_cfg.n_agents
    config.world.n_targets = eval_cfg.n_targets
    config.world.max_steps = eval_cfg.max_steps
    config.maps.eval_split = eval_cfg.split
    return config


def evaluate(config: DictConfig, policy, eval_cfg: EvalConfig | None = None, *, progress=None) -> EvalResult:
    """Play the evaluation protocol with ``policy`` and measure it.

    Args:
        config: an experiment config (``piloc.config.load_config``); its
            world, maps, comm strategy and rewards are used, with the world's
            agents, targets and step limit replaced by ``eval_cfg``'s.
        policy: a :class:`piloc.eval.policies.Policy`.
        eval_cfg: the settings; default :func:`piloc.eval.config.eval_config`
            of ``config``.
        progress: optional ``progress(done_scenarios, total)`` callback.
    Returns:
        an :class:`EvalResult` with episodes in scenario order.
    """
    from piloc.config import resolve_plugins
    from piloc.env.build import load_maps, make_env
    from piloc.eval.config import eval_config
    from piloc.eval.policies import env_options

    started = time.perf_counter()
    eval_cfg = (eval_cfg or eval_config(config)).validate()
    config = evaluation_config(config, eval_cfg)
    from piloc.sim.backend import require_torch_backend

    require_torch_backend(str(config.world.get("backend", "cpu")), "the evaluator")
    batch = eval_cfg.batch
    map_set = load_maps(config, "eval")
    names = [str(name) for name in getattr(map_set, "names", None) or []]
    # A policy that reads the Frontier goal hint gets it whatever the experiment's model.
    env = make_env(config, batch, split="eval", autoreset=False, maps=map_set, threads=eval_cfg.threads,
                   **env_options(policy))
    map_ids, env_seeds = draw_scenarios(eval_cfg.seed, eval_cfg.scenarios, env.sim.n_maps)
    columns = {column: [None] * eval_cfg.scenarios for column in EPISODE_COLUMNS}
    for first in range(0, eval_cfg.scenarios, batch):
        scenario = np.arange(first, min(first + batch, eval_cfg.scenarios))
        padded = np.concatenate([scenario, np.full(batch - len(scenario), scenario[0])])
        episodes = play_batch(env, policy, map_ids[padded], env_seeds[padded])
        for slot, k in enumerate(scenario):
            for column, values in episodes.items():
                columns[column][k] = values[slot]
            columns["scenario"][k] = int(k)
            columns["map_id"][k] = int(map_ids[k])
            columns["env_seed"][k] = int(env_seeds[k])
            columns["map_name"][k] = names[map_ids[k]] if names else str(int(map_ids[k]))
        if progress is not None:
            progress(int(scenario[-1]) + 1, eval_cfg.scenarios)
    records = EpisodeRecords(columns["success"], columns["steps"], columns["targets_found"],
                             columns["messages"], columns["bytes"])
    metrics = compute_metrics(records, eval_cfg.max_steps, eval_cfg.confidence,
                              eval_cfg.bootstrap_samples, eval_cfg.bootstrap_seed, eval_cfg.n_targets)
    agent_steps = sum(columns["agent_steps"])
    share = sum(columns["fallback_steps"]) / agent_steps if agent_steps else 0.0
    return EvalResult(
        experiment=str(config.name), policy=str(getattr(policy, "name", type(policy).__name__)),
        eval=dict(eval_cfg.to_dict(), fallback=str(config.fallback.name)),
        config=OmegaConf.to_container(resolve_plugins(config), resolve=True), episodes=columns,
        metrics=metrics, fallback_share=float(share), wall_time_s=time.perf_counter() - started,
    )


def play_batch(env, policy, map_ids: np.ndarray, env_seeds: np.ndarray) -> dict[str, list]:
    """Play one episode in every environment; per-environment columns of the episodes.

    Meant for environments with ``autoreset=False`` (each freezes at its
    end); with auto-reset only each environment's first episode is recorded.
    """
    B, U = env.batch_size, env.n_agents
    n_targets = env.config.n_targets
    observation = env.reset(seed=[int(s) for s in env_seeds], map_ids=map_ids)
    policy.reset(env, torch.ones(B, dtype=torch.uint8, device=env.device))
    running = torch.ones(B, dtype=torch.bool, device=env.device)
    fallback_steps = torch.zeros(B, dtype=torch.int64, device=env.device)
    agent_steps = torch.zeros(B, dtype=torch.int64, device=env.device)
    out = {key: [None] * B for key in ("success", "steps", "targets_found", "messages", "bytes", "mean_return")}
    while bool(running.any()):
        actions = policy.act(observation, env)
        observation, reward, terminated, truncated, info = env.step(actions)
        agent_steps += running.to(torch.int64) * U
        if "fallback" in info:
            fallback_steps += (info["fallback"].to(torch.bool) & running[:, None]).sum(dim=1)
        final = info.get("final")
        if final is not None:
            ids = final["env_ids"].tolist()
            for slot, b in enumerate(ids):
                if not bool(running[b]):
                    continue  # an auto-reset env's later episode
                found = int(final["targets_found"][slot])
                out["success"][b] = found == n_targets
                out["steps"][b] = int(final["episode_length"][slot])
                out["targets_found"][b] = found
                out["messages"][b] = float(final["messages"][slot])
                out["bytes"][b] = float(final["bytes"][slot])
                out["mean_return"][b] = float(final["episode_return"][slot].mean())
        running &= ~(terminated | truncated)
    out["fallback_steps"] = fallback_steps.tolist()
    out["agent_steps"] = agent_steps.tolist()
    return out


def pool_results(results: list[EvalResult], labels: dict | None = None) -> EvalResult:
    """One :class:`EvalResult` of all episodes of ``results`` (repeats with other seeds, say).

    The metrics are recomputed over the pooled episodes with the first
    result's settings; ``eval["seed"]`` becomes the list of seeds pooled.
    """
    if not results:
        raise ValueError("pool_results needs at least one result")
    first = results[0]
    episodes = {column: [v for result in results for v in result.episodes[column]] for column in EPISODE_COLUMNS}
    settings = dict(first.eval, seed=[result.eval["seed"] for result in results],
                    scenarios=len(episodes["success"]))
    records = EpisodeRecords(episodes["success"], episodes["steps"], episodes["targets_found"],
                             episodes["messages"], episodes["bytes"])
    metrics = compute_metrics(records, first.eval["max_steps"], first.eval["confidence"],
                              first.eval["bootstrap_samples"], first.eval["bootstrap_seed"], first.eval["n_targets"])
    agent_steps = sum(episodes["agent_steps"])
    share = sum(episodes["fallback_steps"]) / agent_steps if agent_steps else 0.0
    return EvalResult(first.experiment, first.policy, settings, first.config, episodes, metrics, float(share),
                      sum(result.wall_time_s for result in results), dict(labels if labels is not None else first.labels))
