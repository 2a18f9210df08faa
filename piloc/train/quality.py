"""Time to quality: how long a run took until its validation success rate first reached a level.

``piloc bench quality RUN_DIR [RUN_DIR ...]`` reads each run's
``metrics.csv`` (the validation rows, :mod:`piloc.train.validation`) and
``config.yaml``, plays the Frontier baseline on the same validation
scenarios (same maps, seeds and step limit; once per distinct world), and
prints one table: wall-clock minutes and agent-steps until the validation SR
first reached 90%, 95% and Frontier's level, and the best validation result.

Wall-clock minutes are the run's own ``wall_time`` (validation included);
they compare runs only when the runs had the machine to themselves.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from omegaconf import OmegaConf

from piloc.pictures.curves import read_metrics

LEVELS = (0.90, 0.95)


def first_reaching(metrics: dict, level: float) -> tuple[float, float] | None:
    """(minutes, agent-steps) of the first validation with SR >= ``level``, or None."""
    for minutes, steps, success in zip(metrics["wall_time"], metrics["agent_steps"], metrics["val_success_rate"]):
        if success == success and success >= level - 1e-12:
            return minutes / 60, steps
    return None


def best_validation(metrics: dict) -> tuple[float, float, float]:
    """(SR, AS, minutes) of the best validation (higher SR, then lower AS)."""
    rows = [(sr, steps, t) for sr, steps, t in zip(metrics["val_success_rate"], metrics["val_average_steps"],
                                                   metrics["wall_time"]) if sr == sr]
    if not rows:
        return math.nan, math.nan, math.nan
    sr, steps, t = max(rows, key=lambda row: (row[0], -row[1]))
    return sr, steps, t / 60


def frontier_on_validation(run_dir: Path) -> float:
    """Frontier's SR on a run's validation scenarios (its experiment's world, the train split)."""
    from piloc.config import load_config
    from piloc.env.build import make_env
    from piloc.eval.policies import FrontierBaseline
    from piloc.train.validation import Validator

    config = load_config(str(run_dir / "config.yaml"))
    train = config.train
    env = make_env(config, int(train.validation_scenarios), split="train", autoreset=False)
    validator = Validator(env, int(train.validation_scenarios), int(train.validation_seed),
                          int(config.world.max_steps))
    return validator.run(FrontierBaseline()).success_rate


def _cell(hit) -> str:
    return "not reached" if hit is None else f"{hit[0]:.1f} min, {hit[1] / 1e6:.2f} M"


def model_label(network) -> str:
    """The network's name as the model config group calls it: paper, egocentric, egocentric-hint(-bias),
    egocentric-frontier-hint-bias; "+ frontier channel" for a frontier channel on another egocentric model."""
    model = str(network.model)
    ego = network.get("egocentric", {}) if model == "egocentric" else {}
    frontier = bool(ego.get("frontier_channel", False))
    if not ego.get("plan_hint", False):
        label = model
    else:
        label = "egocentric-hint-bias" if ego.get("plan_hint_bias", 0.0) else "egocentric-hint"
    if frontier:
        return "egocentric-frontier-hint-bias" if label == "egocentric-hint-bias" else f"{label} + frontier channel"
    return label


def quality_table(run_dirs) -> str:
    """The markdown table of the module doc for ``run_dirs``."""
    frontier_cache: dict[str, float] = {}
    rows = []
    for run_dir in map(Path, run_dirs):
        if not (run_dir / "metrics.csv").is_file() or not (run_dir / "config.yaml").is_file():
            raise FileNotFoundError(f"{run_dir} is not a run folder (no metrics.csv and config.yaml)")
        metrics = read_metrics(run_dir)
        if "val_success_rate" not in metrics or all(v != v for v in metrics["val_success_rate"]):
            raise ValueError(f"{run_dir} has no validation rows (trained with train.validate_every=0?)")
        saved = OmegaConf.load(run_dir / "config.yaml")
        key = OmegaConf.to_yaml({k: saved[k] for k in ("world", "comm", "maps") if k in saved}) + \
            f"{saved.train.validation_scenarios}/{saved.train.validation_seed}"
        if key not in frontier_cache:
            frontier_cache[key] = frontier_on_validation(run_dir)
        frontier = frontier_cache[key]
        sr, steps, minutes = best_validation(metrics)
        rows.append([run_dir.name, model_label(saved.train.network), *(_cell(first_reaching(metrics, level))
                                                                        for level in LEVELS),
                     f"{100 * frontier:.1f}%: {_cell(first_reaching(metrics, frontier))}",
                     f"{100 * sr:.1f}% / {steps:.1f} at {minutes:.1f} min",
                     f"{metrics['wall_time'][-1] / 60:.1f} min, {metrics['agent_steps'][-1] / 1e6:.2f} M"])
    headers = ["run", "model", "val SR >= 90%", "val SR >= 95%", "Frontier's val SR", "best val SR / AS", "whole run"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="piloc bench quality", description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders (metrics.csv, config.yaml)")
    args = parser.parse_args(argv)
    print(quality_table(args.run_dirs))
    return 0
