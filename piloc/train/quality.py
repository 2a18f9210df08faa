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
import dataclasses
import functools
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


def frontier_on_validation(config_path: Path) -> float:
    """Frontier's SR on a run's validation scenarios (its experiment's world, the train split).

    ``config_path``: the run's ``config.yaml`` (or a shipped policy's ``NAME.yaml``).
    """
    from piloc.config import load_config
    from piloc.env.build import make_env
    from piloc.eval.policies import FrontierBaseline
    from piloc.train.validation import Validator

    config = load_config(str(config_path))
    train = config.train
    env = make_env(config, int(train.validation_scenarios), split="train", autoreset=False)
    validator = Validator(env, int(train.validation_scenarios), int(train.validation_seed),
                          int(config.world.max_steps))
    return validator.run(FrontierBaseline()).success_rate


def _cell(hit) -> str:
    return "not reached" if hit is None else f"{hit[0]:.1f} min, {hit[1] / 1e6:.2f} M"


#: The settings that make a network's architecture; ``critic_input`` is left out
#: because experiments (IPPO) change it on top of a model.
_ARCHITECTURE = ("model", "action_mask", "critic_scalars", "paper", "egocentric")


def _architecture(network) -> dict:
    """A network config's architecture settings as plain Python (lists as tuples), defaults filled in."""
    from piloc.train.config import NetworkConfig

    values = network if isinstance(network, dict) else OmegaConf.to_container(OmegaConf.create(network))
    settings = dataclasses.asdict(NetworkConfig.from_dict(values))
    if settings["model"] == "paper":
        settings["egocentric"] = None  # unused by the paper network
    else:
        settings["paper"] = None
    tuples = {key: tuple(value) if isinstance(value, list) else value
              for key, value in settings.items() if key in _ARCHITECTURE and not isinstance(value, dict)}
    for key in ("paper", "egocentric"):
        if settings[key] is not None:
            tuples[key] = {k: tuple(v) if isinstance(v, list) else v for k, v in settings[key].items()}
    return tuples


@functools.lru_cache(maxsize=1)
def _model_configs() -> tuple[tuple[str, dict], ...]:
    """(name, architecture) of every file of the ``model`` config group."""
    from piloc.config import group_choices, load_config, train_config

    return tuple((name, _architecture(dataclasses.asdict(train_config(load_config("piloc", [f"model={name}"]))
                                                          .network)))
                 for name in group_choices("model"))


def model_label(network) -> str:
    """The network's name as the model config group calls it (``paper``, ``egocentric``, ...,
    ``egocentric-lean``): the group file with the same architecture, ``critic_input`` aside.

    ``network`` is a run's ``train.network`` (DictConfig or dict; missing keys take the
    defaults). A network no group file gives is described by its traits, e.g.
    "egocentric + frontier channel", or "egocentric-hint + other settings" when
    it has a file's traits but other widths, strides or switches.
    """
    mine = _architecture(network)
    known = dict(_model_configs())
    for name, architecture in known.items():
        if architecture == mine:
            return name
    label = mine["model"]
    ego = mine.get("egocentric")
    if ego is not None and ego["plan_hint"]:
        label = "egocentric-hint-bias" if ego["plan_hint_bias"] else "egocentric-hint"
    if ego is not None and ego["frontier_channel"]:
        label = "egocentric-frontier-hint-bias" if label == "egocentric-hint-bias" else f"{label} + frontier channel"
    if label in known:
        # The traits match a group file, so something else differs: widths, strides, the mask...
        label += " + other settings"
    return label


def run_files(path) -> tuple[str, Path, Path]:
    """(name, metrics CSV, config YAML) of a run folder (``metrics.csv``, ``config.yaml``) or of a
    shipped policy file ``NAME.pt`` (``NAME-metrics.csv`` and ``NAME.yaml`` beside it)."""
    path = Path(path)
    if path.suffix == ".pt":
        name, metrics, config = path.stem, path.with_name(f"{path.stem}-metrics.csv"), path.with_name(f"{path.stem}.yaml")
        what = "a shipped policy file (NAME.pt with NAME-metrics.csv and NAME.yaml beside it)"
    else:
        name, metrics, config = path.name, path / "metrics.csv", path / "config.yaml"
        what = "a run folder (metrics.csv and config.yaml)"
    missing = [str(file) for file in (metrics, config) if not file.is_file()]
    if missing:
        raise FileNotFoundError(f"{path} is not {what}: {' and '.join(missing)} not found")
    return name, metrics, config


def quality_table(run_dirs) -> str:
    """The markdown table of the module doc for ``run_dirs`` (run folders or shipped ``NAME.pt`` files)."""
    frontier_cache: dict[str, float] = {}
    rows = []
    for run_dir in run_dirs:
        name, metrics_path, config_path = run_files(run_dir)
        metrics = read_metrics(metrics_path)
        if "val_success_rate" not in metrics or all(v != v for v in metrics["val_success_rate"]):
            raise ValueError(f"{run_dir} has no validation rows (trained with train.validate_every=0?)")
        saved = OmegaConf.load(config_path)
        key = OmegaConf.to_yaml({k: saved[k] for k in ("world", "comm", "maps") if k in saved}) + \
            f"{saved.train.validation_scenarios}/{saved.train.validation_seed}"
        if key not in frontier_cache:
            frontier_cache[key] = frontier_on_validation(config_path)
        frontier = frontier_cache[key]
        sr, steps, minutes = best_validation(metrics)
        rows.append([name, model_label(saved.train.network), *(_cell(first_reaching(metrics, level))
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
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                        help="run folders (metrics.csv, config.yaml) or shipped policy files NAME.pt "
                             "(NAME-metrics.csv, NAME.yaml beside them), e.g. piloc/policies/piloc-paper.pt")
    args = parser.parse_args(argv)
    print(quality_table(args.run_dirs))
    return 0
