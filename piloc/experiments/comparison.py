"""Table 1 of the paper: learned policies against Frontier and random, hybrid fallback on and off.

Methods are trained checkpoints named on the command line
(``--checkpoint PILOC=runs/piloc/policy.pt``) or in a small YAML file
(``--methods methods.yaml``)::

    methods:
      - name: PILOC                  # table label; matched to the paper's rows by name
        checkpoint: runs/piloc/policy.pt
        experiment: piloc            # optional; default --experiment
      - name: IPPO
        checkpoint: runs/ippo/policy.pt

Every learned method runs twice, with the fallback planner off ("none")
and on ("hybrid", the paper's test-time setting); Frontier and random run
without it. Also :func:`main_job`, the README's main job.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from piloc.experiments import paper
from piloc.experiments.common import POLICY_DIR, Plan, add_common_arguments, check_file, parse_assignments, plan_from
from piloc.experiments.report import (Series, Settings, bar_chart, cell, markdown_table, paper_cell, series_of,
                                      summarize, write_results)

#: Shipped checkpoints the main job looks for: file stem -> table label.
SHIPPED = {"piloc": "PILOC", "ippo": "IPPO"}
METRICS = ("SR", "AS", "SV", "ANTO")


@dataclass
class Method:
    """One row group of the table: a policy, and the fallbacks it runs with."""

    name: str
    policy: str
    checkpoint: str | None = None
    experiment: str | None = None
    fallbacks: tuple[str, ...] = ("none",)


def baselines() -> list[Method]:
    return [Method("Frontier", "frontier"), Method("random", "random")]


def learned(name: str, checkpoint: str, experiment: str | None = None) -> Method:
    return Method(name, "checkpoint", check_file(checkpoint, name), experiment, ("none", "hybrid"))


def read_methods(path: str) -> list[Method]:
    """Learned methods from a YAML file (module doc)."""
    from omegaconf import OmegaConf

    loaded = OmegaConf.to_container(OmegaConf.load(path))
    entries = loaded.get("methods") if isinstance(loaded, dict) else None
    if not isinstance(entries, list):
        raise ValueError(f"{path}: expected a top-level 'methods:' list of {{name, checkpoint, experiment}}")
    methods = []
    for i, entry in enumerate(entries):
        unknown = set(entry) - {"name", "checkpoint", "experiment"} if isinstance(entry, dict) else {"?"}
        if unknown or "name" not in entry or "checkpoint" not in entry:
            raise ValueError(f"{path}: methods[{i}] needs name and checkpoint (optional experiment); "
                             f"got {entry!r}")
        checkpoint = Path(entry["checkpoint"])
        if not checkpoint.is_absolute():
            checkpoint = Path(path).parent / checkpoint
        methods.append(learned(str(entry["name"]), str(checkpoint), entry.get("experiment")))
    return methods


def row_label(method: Method, fallback: str) -> str:
    return method.name if fallback == "none" else f"{method.name} + {fallback}"


def run_comparison(methods: list[Method], plan: Plan, notes: list[str] = (), log=print) -> Path:
    """Evaluate ``methods`` (learned ones first, then the baselines you pass) and write the results folder."""
    jobs, rows = [], []
    for method in methods:
        for fallback in method.fallbacks:
            label = row_label(method, fallback)
            rows.append((label, method))
            job = {"policy": method.policy, "checkpoint": method.checkpoint, "eval": {"fallback": fallback}}
            if method.experiment:
                job["experiment"] = method.experiment
            key = label.lower().replace(" + ", "-").replace(" ", "-")
            jobs += plan.jobs(key, {"method": label}, **job)
    results, wall = plan.run(jobs, log)
    summaries = {s.labels["method"]: s for s in summarize(results, ["method"])}
    table_rows = []
    for label, method in rows:
        summary = summaries[label]
        reported = paper.comparison_row(method.name)
        row = [label]
        for name in METRICS:
            row += [cell(summary, name), paper_cell(name, reported.get(name))]
        row += [cell(summary, "messages"), f"{100 * summary.pooled.fallback_share:.1f}%"]
        table_rows.append(row)
    headers = ["method"]
    for name in METRICS:
        headers += [name, f"paper {name}"]
    headers += ["messages/episode", "fallback share"]
    table = markdown_table(headers, table_rows)
    labels = [label for label, _ in rows]
    ordered = [summaries[label] for label in labels]
    panels = {}
    for name in ("SR", "AS"):
        reported = [paper.comparison_row(method.name).get(name) for _, method in rows]
        panels[name] = [series_of("ours", ordered, name),
                        Series("paper", reported, note="n/a")]
    bar_chart(plan.out_dir / "comparison.png", labels, panels, "Comparison (paper table 1)")
    missing = [m for m in paper.COMPARISON if m not in {method.name for _, method in rows}]
    all_notes = list(notes) + [
        "paper numbers are table 1 of the paper; they appear beside every row of that method (the paper "
        "enables the hybrid mechanism at test time, so compare its PILOC with our 'PILOC + hybrid').",
        f"paper rows without a method here: {', '.join(missing)}." if missing else "",
        "our Frontier baseline is the nearest-frontier planner of piloc.planning (goal claims between agents "
        "in comm range); the paper does not describe its Frontier implementation.",
    ]
    sections = [
        "## Table 1: comparison", table, "![SR and AS](comparison.png)",
        "## Notes", "\n".join(f"- {note}" for note in all_notes if note),
    ]
    settings = Settings(plan.experiment, plan.scenarios, plan.seeds, plan.max_steps, plan.backend, plan.workers,
                        plan.quick, plan.overrides, wall)
    data = {"rows": [dict(summaries[label].to_dict(), paper=paper.comparison_row(method.name))
                     for label, method in rows]}
    path = write_results(plan.out_dir, "PILOC comparison", settings, sections, data)
    if log is not None:
        log(table)
        for note in notes:
            log(f"note: {note}")
        log(f"wrote {path}")
    return path


def loader_available() -> bool:
    """Whether the trainer's checkpoint loader can be imported."""
    try:
        from piloc.train.policy import load_policy  # noqa: F401
    except ImportError:
        return False
    return True


def main_job(quick: bool = True, out_dir: str = "results/main") -> int:
    """The README's main job: the comparison on the shipped checkpoints and the baselines, real test maps.

    Evaluates each shipped checkpoint (``piloc/policies/piloc.pt``, and
    ``ippo.pt`` if present; hybrid off and on), Frontier and random on the
    250 test scenarios of seed 0; ``quick`` runs one seed per method, else
    three. Prints the table and writes ``out_dir/results.md``.
    """
    notes, methods = [], []
    for stem, label in SHIPPED.items():
        path = POLICY_DIR / f"{stem}.pt"
        if path.is_file() and loader_available():
            methods.append(learned(label, str(path)))
        elif path.is_file():
            notes.append(f"{path} exists but piloc.train.policy.load_policy is not available: skipping {label}")
        elif stem == "piloc":
            notes.append(f"no shipped checkpoint at {path}: comparing Frontier and random only "
                         "(train one with the trainer and copy it there)")
    plan = Plan(out_dir=Path(out_dir), seeds=[0] if quick else [0, 1, 2], quick=quick)
    for note in notes:
        print(f"note: {note}")
    run_comparison(methods + baselines(), plan, notes)
    return 0


def run(args: argparse.Namespace) -> int:
    plan = plan_from(args, "results/comparison")
    methods = [learned(name, path) for name, path in parse_assignments(args.checkpoint, "NAME").items()]
    if args.methods:
        methods += read_methods(args.methods)
    notes = [] if methods else ["no learned method given (--checkpoint NAME=PATH or --methods FILE): "
                                "comparing Frontier and random only"]
    run_comparison(methods + baselines(), plan, notes)
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("comparison", help="paper table 1: learned policies vs Frontier and random",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--checkpoint", action="append", metavar="NAME=PATH",
                        help="a learned method to compare (repeatable), e.g. PILOC=runs/piloc/policy.pt")
    parser.add_argument("--methods", metavar="FILE", help="YAML list of learned methods (see description)")
    parser.set_defaults(handler=run)
