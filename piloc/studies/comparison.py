"""Table 1 of the paper: learned policies against Frontier and random, hybrid fallback on and off, beside an omniscient reference.

Out of the box the table has every shipped learned method
(``piloc.studies.shipped``: PILOC over its shipped training seeds, PILOC
with the paper's network, IPPO, MASAC and QMIX), Frontier, random and the
omniscient reference (:mod:`piloc.eval.omniscient`: agents that know the
map and where the targets are; a yardstick, not a method). More methods are named on the command line
(``--checkpoint PILOC=runs/piloc/policy.pt``, repeatable; several files
under one name are training seeds of one method) or in a small YAML file
(``--methods methods.yaml``)::

    methods:
      - name: PILOC                  # table label; matched to the paper's rows by name
        checkpoint: runs/piloc/policy.pt
        experiment: piloc            # optional; default --experiment
      - name: IPPO
        checkpoint: runs/ippo/policy.pt

Every learned method runs twice, with the fallback planner off ("none")
and on ("hybrid", the paper's test-time setting; ``--fallback NAME``,
repeatable, names other planners instead), with sampled actions
(``--greedy`` adds the argmax policy); the baselines run without a
fallback. A method with several training seeds is one row over all their
episodes, with the spread across training seeds beside it and each seed
in its own table below. Also :func:`main_job`, the README's main job.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piloc.eval.paired import HEADERS as PAIRED_HEADERS
from piloc.eval.paired import UNPAIRED_CELLS, NoSharedScenarios, paired_difference
from piloc.studies import paper, shipped
from piloc.studies.common import Plan, add_common_arguments, check_file, plan_from
from piloc.studies.report import (
    Series,
    Settings,
    bar_chart,
    cell,
    markdown_table,
    paper_cell,
    series_of,
    summarize,
    write_results,
)

METRICS = ("SR", "AS", "SV", "ANTO")
MODES = ("sampled", "greedy")


@dataclass
class Method:
    """One row group of the table: a policy (one checkpoint per training seed) and its fallbacks."""

    name: str
    policy: str
    checkpoints: list[str] = field(default_factory=list)
    experiment: str | None = None
    fallbacks: tuple[str, ...] = ("none",)
    modes: tuple[str, ...] = ("sampled",)

    @property
    def paper_name(self) -> str:
        return shipped.PAPER_ROW.get(self.name, self.name)


#: The label of the omniscient reference row (piloc.eval.omniscient): not a method, a yardstick.
OMNISCIENT = "omniscient (reference)"


def baselines() -> list[Method]:
    """Frontier and random, and the omniscient reference, which knows the map and where the targets are."""
    return [Method("Frontier", "frontier"), Method("random", "random"), Method(OMNISCIENT, "omniscient")]


#: The fallback planners every learned method plays with unless ``--fallback`` names others.
FALLBACKS = ("none", "hybrid")


def check_fallbacks(names) -> tuple[str, ...]:
    """``names`` as a tuple, each checked to be a fallback planner ``fallback=NAME`` can choose (ConfigError if not)."""
    from piloc.config import load_config

    names = tuple(dict.fromkeys(names))  # in the given order, each once
    for name in names:
        load_config("piloc", [f"fallback={name}"])  # names the installed planners when it is none of them
    return names


def learned(name: str, checkpoints, experiment: str | None = None, greedy: bool = False,
            fallbacks: tuple[str, ...] = FALLBACKS) -> Method:
    files = [checkpoints] if isinstance(checkpoints, str) else list(checkpoints)
    return Method(name, "checkpoint", [check_file(path, name) for path in files], experiment, tuple(fallbacks),
                  MODES if greedy else ("sampled",))


def shipped_methods(folder: Path | None = None, greedy: bool = False,
                    fallbacks: tuple[str, ...] = FALLBACKS) -> list[Method]:
    """The learned methods whose files exist in ``folder`` (default: the shipped policies), in table order."""
    return [learned(name, files, greedy=greedy, fallbacks=fallbacks) for name, stems in shipped.COMPARISON.items()
            if (files := shipped.existing(stems, folder))]


def read_methods(path: str, greedy: bool = False, fallbacks: tuple[str, ...] = FALLBACKS) -> list[Method]:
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
        methods.append(learned(str(entry["name"]), str(checkpoint), entry.get("experiment"), greedy, fallbacks))
    return methods


def row_label(method: Method, fallback: str, mode: str = "sampled") -> str:
    label = method.name if fallback == "none" else f"{method.name} + {fallback}"
    return f"{label}, greedy" if mode == "greedy" else label


def _spread(values: list[float], percent: bool) -> str:
    if len(values) < 2:
        return "—"
    scale = 100.0 if percent else 1.0
    return f"{scale * float(np.std(values, ddof=1)):.1f}"


def default_model() -> str:
    """The name of the piloc experiment's model in the ``model`` config group."""
    from omegaconf import OmegaConf

    from piloc.config import load_config, train_config
    from piloc.train.quality import model_label

    return model_label(OmegaConf.structured(train_config(load_config("piloc")).network))


def paired_rows(summaries: dict, labels: list[str], reference: str) -> tuple[list[list[str]], dict]:
    """Each row's :class:`~piloc.eval.paired.PairedDifference` against the ``reference`` row, as table rows and JSON.

    Nothing when no row is labelled ``reference``.
    """
    if reference not in summaries:
        return [], {}
    against = summaries[reference].runs
    confidence = float(against[0].eval["confidence"])
    rows, data = [], {}
    for label in labels:
        if label == reference:
            continue
        try:
            difference = paired_difference(summaries[label].runs, against, confidence)
        except NoSharedScenarios:
            # Played other scenarios (an experiment with other eval settings): nothing to pair,
            # which must not cost the table the evaluations already run.
            rows.append([label, *UNPAIRED_CELLS])
            continue
        rows.append([label] + difference.cells())
        data[label] = difference.to_dict()
    return rows, data


def run_comparison(methods: list[Method], plan: Plan, notes: list[str] = (), log=print,
                   reference: str = "Frontier") -> Path:
    """Evaluate ``methods`` (learned ones first, then the baselines you pass) and write the results folder.

    ``reference``: the row every other row is compared with scenario by
    scenario (:mod:`piloc.eval.paired`), when one has that label.
    """
    jobs, rows = [], []
    for method in methods:
        for mode in method.modes:
            for fallback in method.fallbacks:
                label = row_label(method, fallback, mode)
                rows.append((label, method))
                key = label.lower().replace(" + ", "-").replace(", ", "-").replace(" ", "-")
                key = key.replace("(", "").replace(")", "")
                extra = {"fallback": fallback, "deterministic": mode == "greedy"}
                for seed_index, checkpoint in enumerate(method.checkpoints or [None]):
                    job = {"policy": method.policy, "checkpoint": checkpoint, "eval": dict(extra)}
                    if method.experiment:
                        job["experiment"] = method.experiment
                    suffix = f"-t{seed_index + 1}" if len(method.checkpoints) > 1 else ""
                    jobs += plan.jobs(key + suffix, {"method": label, "train_seed": seed_index + 1}, **job)
    results, wall = plan.run(jobs, log)
    summaries = {s.labels["method"]: s for s in summarize(results, ["method"])}
    per_training_seed = {(s.labels["method"], s.labels["train_seed"]): s
                         for s in summarize(results, ["method", "train_seed"])}
    table_rows, seed_rows = [], []
    for label, method in rows:
        summary = summaries[label]
        reported = paper.comparison_row(method.paper_name)
        row = [label]
        for name in METRICS:
            row += [cell(summary, name), paper_cell(name, reported.get(name))]
        seeds = [per_training_seed[(label, i + 1)] for i in range(max(1, len(method.checkpoints)))]
        spread = f"{len(seeds)}: SR {_spread([s.metric('SR').value for s in seeds], True)} pt, " \
                 f"AS {_spread([s.metric('AS').value for s in seeds], False)}" if len(seeds) > 1 else "—"
        trained = shipped.describe_training(method.checkpoints) if method.checkpoints else "—"
        row += [spread, trained, cell(summary, "messages"), f"{100 * summary.pooled.fallback_share:.1f}%"]
        table_rows.append(row)
        if len(seeds) > 1:
            for i, seed in enumerate(seeds):
                seed_rows.append([label, str(i + 1), method.checkpoints[i].rsplit("/", 1)[-1],
                                  cell(seed, "SR"), cell(seed, "AS"), cell(seed, "ANTO")])
    headers = ["method"]
    for name in METRICS:
        headers += [name, f"paper {name}"]
    headers += ["training seeds: sd", "trained for", "messages/episode", "fallback share"]
    table = markdown_table(headers, table_rows)
    labels = [label for label, _ in rows]
    ordered = [summaries[label] for label in labels]
    panels = {}
    for name in ("SR", "AS"):
        reported = [paper.comparison_row(method.paper_name).get(name) for _, method in rows]
        panels[name] = [series_of("ours", ordered, name),
                        Series("paper", reported, note="n/a")]
    bar_chart(plan.out_dir / "comparison.png", labels, panels, "Comparison (paper table 1)")
    named = {method.paper_name for _, method in rows}
    missing = [m for m in paper.COMPARISON if m not in named]
    all_notes = list(notes) + [
        "paper numbers are table 1 of the paper; they appear beside every row of that method (the paper "
        "enables the hybrid mechanism at test time, so compare its PILOC with our 'PILOC + hybrid').",
        "'PILOC (paper model)' is the paper-faithful setting: the paper's whole-map network without the "
        f"action mask (model=paper); 'PILOC' is the piloc experiment's default model, egocentric and masked "
        f"(model={default_model()}; docs/how-to/train.md).",
        "a method with several training seeds pools their episodes; 'training seeds: sd' is the standard "
        "deviation of SR (percentage points) and AS across the training seeds.",
        "'trained for': agent-steps and wall minutes of training up to the update the policy file was saved at, "
        "from the run's metrics; methods trained for different budgets are not a like-for-like comparison.",
        f"paper rows without a method here: {', '.join(missing)}." if missing else "",
        "our Frontier baseline is the nearest-frontier planner of piloc.eval.frontier (goal claims between agents "
        "in comm range); the paper does not describe its Frontier implementation.",
        f"'{OMNISCIENT}' is not a competitor: its agents know the map and every target's cell and walk shortest "
        "paths to them (piloc.eval.omniscient); the gap between a method's AS and its AS is the cost of not "
        "knowing where the targets are." if OMNISCIENT in named else "",
    ]
    sections = ["## Table 1: comparison", table, "![SR and AS](comparison.png)"]
    against_rows, against_data = paired_rows(summaries, labels, reference)
    if against_rows:
        level = round(100 * float(summaries[reference].runs[0].eval["confidence"]))
        sections += [f"## Paired against {reference}", paired_text(reference, level),
                     markdown_table(["method", *PAIRED_HEADERS], against_rows)]
    if seed_rows:
        sections += ["## Each training seed", markdown_table(["method", "training seed", "file", "SR", "AS", "ANTO"],
                                                              seed_rows)]
    sections += ["## Notes", "\n".join(f"- {note}" for note in all_notes if note)]
    settings = Settings(plan.experiment, plan.scenarios, plan.seeds, plan.max_steps, plan.backend, plan.workers,
                        plan.quick, plan.overrides, wall)
    data = {"rows": [dict(summaries[label].to_dict(), paper=paper.comparison_row(method.paper_name),
                          checkpoints=method.checkpoints,
                          training_seeds=[per_training_seed[(label, i + 1)].to_dict()
                                          for i in range(len(method.checkpoints))] if len(method.checkpoints) > 1
                          else [], paired={"reference": reference, **against_data[label]} if label in against_data
                          else None)
                     for label, method in rows]}
    path = write_results(plan.out_dir, "PILOC comparison", settings, sections, data)
    if log is not None:
        log(table)
        for note in notes:
            log(f"note: {note}")
        log(f"wrote {path}")
    return path


def paired_text(reference: str, level: int = 95) -> str:
    """The paragraph above the paired table: what its columns mean (``level``: the intervals' confidence, %)."""
    return (f"Every row minus {reference}, scenario by scenario on the scenarios both played "
            "(piloc.eval.paired): the SR difference in percentage points and the AS difference in steps, each "
            f"with its {level}% interval; the episode pairs (one of the row's, one of {reference}'s, on the same "
            "scenario; scaled to one pair a scenario) where only the row's / only "
            f"{reference}'s episode succeeded; and p of no SR difference (McNemar's exact test when both have one "
            "episode a scenario, else the normal test of the mean difference): a p above 0.05 means these "
            "scenarios cannot tell the two apart. With only a handful of scenarios where the two disagree, read p "
            "rather than the interval, a normal approximation that is too narrow there.")


def loader_available() -> bool:
    """Whether the trainer's checkpoint loader can be imported."""
    try:
        from piloc.train.policy import load_policy  # noqa: F401
    except ImportError:
        return False
    return True


def main_job(quick: bool = True, out_dir: str = "results/main") -> int:
    """The README's main job: the comparison on the shipped checkpoints and the baselines, real test maps.

    Evaluates each shipped learned method (``piloc.studies.shipped``;
    hybrid off and on), Frontier, random and the omniscient reference on the 250 test scenarios of
    seed 0; ``quick`` runs one seed per method, else three. Prints the
    table and writes ``out_dir/results.md``.
    """
    notes = []
    methods = shipped_methods() if loader_available() else []
    if not methods:
        notes.append("no shipped checkpoint found (piloc/policies): comparing the baselines only "
                     "(train one with piloc train and copy its policy there)")
    plan = Plan(out_dir=Path(out_dir), seeds=[0] if quick else [0, 1, 2], quick=quick)
    for note in notes:
        print(f"note: {note}")
    run_comparison(methods + baselines(), plan, notes)
    return 0


def run(args: argparse.Namespace) -> int:
    plan = plan_from(args, "results/comparison")
    given: dict[str, list[str]] = {}
    for value in args.checkpoint or []:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--checkpoint {value!r} must look like NAME=PATH")
        given.setdefault(name, []).append(path)
    fallbacks = check_fallbacks(args.fallback) if args.fallback else FALLBACKS
    methods = [learned(name, paths, greedy=args.greedy, fallbacks=fallbacks) for name, paths in given.items()]
    if args.methods:
        methods += read_methods(args.methods, args.greedy, fallbacks)
    notes = []
    if not args.no_shipped:
        folder = Path(args.checkpoint_dir) if args.checkpoint_dir else None
        names = {method.name for method in methods}
        methods = [m for m in shipped_methods(folder, args.greedy, fallbacks) if m.name not in names] + methods
    if not methods:
        notes.append("no learned method (none shipped, none given with --checkpoint NAME=PATH or --methods "
                     "FILE): comparing the baselines only")
    labels = [row_label(m, fallback, mode) for m in methods + baselines() for mode in m.modes for fallback in m.fallbacks]
    if args.paired_against not in labels:
        raise ValueError(f"--paired-against {args.paired_against!r} is not a row of this table; its rows are: "
                         + ", ".join(labels))
    run_comparison(methods + baselines(), plan, notes, reference=args.paired_against)
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("comparison", help="paper table 1: learned policies vs Frontier, random and an omniscient reference",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--checkpoint", action="append", metavar="NAME=PATH",
                        help="a learned method to compare (repeatable; the same NAME again adds a training seed), "
                             "e.g. PILOC=runs/piloc/policy.pt")
    parser.add_argument("--methods", metavar="FILE", help="YAML list of learned methods (see description)")
    parser.add_argument("--checkpoint-dir", metavar="DIR",
                        help="folder with the shipped file names (piloc.pt, piloc-seed2.pt, ippo.pt, ...) to use "
                             "instead of the package's piloc/policies")
    parser.add_argument("--no-shipped", action="store_true", help="leave out the shipped policies")
    parser.add_argument("--greedy", action="store_true",
                        help="also evaluate every learned method with greedy (argmax) actions")
    parser.add_argument("--fallback", action="append", metavar="NAME",
                        help="a fallback planner every learned method plays with, one row each (repeatable; "
                             "default: none and hybrid), e.g. --fallback none --fallback late-frontier")
    parser.add_argument("--paired-against", metavar="ROW", default="Frontier",
                        help="the row every other row is compared with scenario by scenario (default: Frontier)")
    parser.set_defaults(handler=run)
