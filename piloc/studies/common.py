"""What every experiment command shares: its arguments, seeds, jobs and the checkpoint folder."""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

from piloc.studies.grid import BACKENDS, EvalJob, run_grid

#: Where shipped checkpoints live: ``piloc/policies/<name>.pt``.
POLICY_DIR = Path(__file__).resolve().parent.parent / "policies"
#: Seeds per configuration by default, full and --quick.
DEFAULT_SEEDS, QUICK_SEEDS = 3, 1
#: The command-line flag that sets each evaluation value a plan gives every run.
PLAN_FLAGS = {"scenarios": "--scenarios N", "max_steps": "--max-steps N", "seed": "--seeds K or --first-seed S"}


@dataclass
class Plan:
    """How an experiment runs: its seeds, scenario budget, backend and output folder."""

    out_dir: Path
    experiment: str = "piloc"
    overrides: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    scenarios: int = 250
    max_steps: int = 250
    backend: str = "process"
    workers: int = 2
    quick: bool = False
    address: str | None = None

    def eval(self, seed: int, **values) -> dict:
        """EvalConfig values of one run."""
        return {"scenarios": self.scenarios, "max_steps": self.max_steps, "seed": seed, **values}

    def jobs(self, key: str, labels: dict, **job) -> list[EvalJob]:
        """One job per seed of a configuration; ``job`` holds EvalJob fields, ``eval`` extra EvalConfig values."""
        extra = job.pop("eval", {})
        self.refuse_replaced(self.eval(0, **extra), job.get("overrides", []))
        job.setdefault("experiment", self.experiment)
        job["overrides"] = list(self.overrides) + list(job.get("overrides", []))
        return [EvalJob(key=f"{key}-s{seed}", labels=dict(labels, seed=seed), eval=self.eval(seed, **extra),
                        out_dir=str(self.out_dir / "runs" / f"{key}-s{seed}"), **job)
                for seed in self.seeds]

    def refuse_replaced(self, values: dict, own_overrides=()) -> None:
        """Refuse the user's overrides that a configuration's runs would replace.

        A run's evaluation settings ``values`` (an EvalConfig dict) replace the
        same ``eval.*`` keys of the config, ``eval.n_agents`` / ``n_targets`` /
        ``max_steps`` replace the ``world.*`` ones, and the experiment's own
        overrides of the configuration (``own_overrides``, applied after the
        user's) replace the same keys, so such an override would silently do
        nothing.
        """
        from piloc.eval.config import (
            REPLACED_WORLD_SETTINGS,
            override_key,
            refuse_replaced_overrides,
        )

        def instead(key: str, otherwise: str) -> str:
            return f"give {PLAN_FLAGS[key]} instead" if key in PLAN_FLAGS else otherwise

        replaced = {f"eval.{key}": f"the experiment sets eval.{key} for each run; "
                                   + instead(key, "it cannot be changed here")
                    for key in values}
        for world_key, eval_key in REPLACED_WORLD_SETTINGS.items():
            own = f"eval.{eval_key}" in replaced
            how = instead(eval_key, "this experiment varies it itself" if own else f"give eval.{eval_key}=N instead")
            replaced[world_key] = f"each run plays eval.{eval_key}, which replaces {world_key}; {how}"
        for key in map(override_key, own_overrides):
            replaced[key] = f"the experiment sets {key} for each of its runs; it cannot be changed here"
        refuse_replaced_overrides(self.overrides, replaced)

    def run(self, jobs: list[EvalJob], log=print):
        started = time.perf_counter()
        if log is not None:
            log(f"running {len(jobs)} evaluations ({self.backend} backend, {self.workers} workers)")
        results = run_grid(jobs, self.backend, self.workers, log=log, address=self.address)
        return results, time.perf_counter() - started


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="overrides of the base experiment config for every run, e.g. world.view_radius=4")
    parser.add_argument("--experiment", default="piloc", help="base experiment config (default: piloc)")
    parser.add_argument("--quick", action="store_true",
                        help=f"a preview: {QUICK_SEEDS} seed per configuration and fewer sweep points")
    parser.add_argument("--seeds", type=int,
                        help=f"seeds per configuration, each a separate evaluation (default: {DEFAULT_SEEDS}, "
                             f"--quick: {QUICK_SEEDS})")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed .. first-seed+K-1 (default: 0)")
    parser.add_argument("--scenarios", type=int, default=250, help="scenarios per evaluation (default: 250)")
    parser.add_argument("--max-steps", type=int, default=250, help="episode step limit (default: 250)")
    parser.add_argument("--out", metavar="DIR", help="results folder (default: results/<experiment>)")
    parser.add_argument("--backend", choices=BACKENDS, default="process",
                        help="process: local process pool (default); ray: Ray Tune (pip install \"piloc[ray]\"); "
                             "serial: in this process")
    parser.add_argument("--workers", type=int, default=2, help="evaluations at once (default: 2)")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="--backend ray: the Ray cluster to run on (default: RAY_ADDRESS, else a local instance)")


def plan_from(args: argparse.Namespace, default_out: str) -> Plan:
    for key in ("seeds", "scenarios", "max_steps", "workers"):
        value = getattr(args, key)
        if value is not None and value < 1:
            raise ValueError(f"--{key.replace('_', '-')} {value} is not allowed; give an integer >= 1")
    if any("=" not in value for value in args.overrides):
        stray = next(value for value in args.overrides if "=" not in value)
        raise ValueError(f"{stray!r} is not a key=value override (the base config is chosen with --experiment)")
    count = args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    return Plan(
        out_dir=Path(args.out or default_out), experiment=args.experiment, overrides=list(args.overrides),
        seeds=list(range(args.first_seed, args.first_seed + count)), scenarios=args.scenarios,
        max_steps=args.max_steps, backend=args.backend, workers=args.workers, quick=args.quick,
        address=args.address,
    )


def parse_assignments(values: list[str] | None, what: str) -> dict[str, str]:
    """``["NAME=PATH", ...]`` -> ``{NAME: PATH}``."""
    pairs = {}
    for value in values or []:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--checkpoint {value!r} must look like {what}=PATH")
        pairs[name] = path
    return pairs


def check_file(path: str, what: str) -> str:
    if not Path(path).is_file():
        raise FileNotFoundError(f"{what}: checkpoint {path} does not exist")
    return path
