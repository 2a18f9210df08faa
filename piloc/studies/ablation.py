"""Figure 6 of the paper: success rate and average steps of the four PILOC variants.

The variants are experiment configs: ``piloc-com-ph`` (neither mechanism),
``piloc-ph`` (communication only), ``piloc-com`` (pheromone only) and
``piloc`` (both). Each needs its own trained checkpoint, given with
``--checkpoint VARIANT=PATH`` (repeat a variant for more training seeds) or
found under the shipped names of :data:`piloc.studies.shipped.ABLATION`
in ``--checkpoint-dir`` (default: the package's ``piloc/policies``, where
every variant, the full model too, is trained for one budget). A variant
without one is shown as "not trained", never with invented numbers.

Beside them, the Frontier baseline runs in each variant's world (it needs
no training, and shows what the comm change alone does to a planner that
ignores the pheromone).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from piloc.eval.paired import HEADERS as PAIRED_HEADERS
from piloc.eval.paired import paired_difference
from piloc.studies import paper, shipped
from piloc.studies.common import (
    POLICY_DIR,
    Plan,
    add_common_arguments,
    check_file,
    plan_from,
)
from piloc.studies.report import (
    NOT_TRAINED,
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

VARIANTS = tuple(paper.ABLATION)
#: The variant with both mechanisms, which the paired table compares the others with.
FULL = "piloc"


def find_checkpoints(given: dict[str, list[str]], folder: Path | None) -> dict[str, list[str]]:
    """Variant -> checkpoint paths (one per training seed): the given ones, else the shipped names in ``folder``."""
    unknown = set(given) - set(VARIANTS)
    if unknown:
        raise ValueError(f"--checkpoint names unknown variant {sorted(unknown)[0]!r}; variants: {', '.join(VARIANTS)}")
    found = {variant: [check_file(path, variant) for path in paths] for variant, paths in given.items()}
    for variant in VARIANTS:
        files = shipped.existing(shipped.ABLATION[variant], folder) if folder is not None else []
        if variant not in found and files:
            found[variant] = files
    return found


def parse_variants(values: list[str] | None) -> dict[str, list[str]]:
    """``["VARIANT=PATH", ...]`` -> ``{VARIANT: [PATH, ...]}`` (a repeated variant adds a training seed)."""
    given: dict[str, list[str]] = {}
    for value in values or []:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--checkpoint {value!r} must look like VARIANT=PATH")
        given.setdefault(name, []).append(path)
    return given


def run_ablation(checkpoints: dict[str, list[str]], plan: Plan, fallback: str = "hybrid", log=print) -> Path:
    """Evaluate every variant that has checkpoints (all its training seeds), and Frontier in every variant's world."""
    jobs = []
    for variant in VARIANTS:
        for index, checkpoint in enumerate(checkpoints.get(variant, [])):
            suffix = f"-t{index + 1}" if len(checkpoints[variant]) > 1 else ""
            jobs += plan.jobs(f"{variant}-learned{suffix}", {"variant": variant, "policy": "learned",
                                                             "train_seed": index + 1},
                              experiment=variant, policy="checkpoint", checkpoint=checkpoint,
                              eval={"fallback": fallback})
        jobs += plan.jobs(f"{variant}-frontier", {"variant": variant, "policy": "frontier"}, experiment=variant,
                          policy="frontier", eval={"fallback": "none"})
    results, wall = plan.run(jobs, log)
    summaries = {(s.labels["variant"], s.labels["policy"]): s for s in summarize(results, ["variant", "policy"])}
    learned = [summaries.get((v, "learned")) for v in VARIANTS]
    frontier = [summaries[(v, "frontier")] for v in VARIANTS]
    rows = []
    for variant, mine, reference in zip(VARIANTS, learned, frontier):
        label, reported = paper.ABLATION[variant]
        trained = shipped.describe_training(checkpoints[variant]) if variant in checkpoints else NOT_TRAINED
        rows.append([f"{label} `{variant}`", paper_cell("SR", reported["SR"]), cell(mine, "SR"),
                     paper_cell("AS", reported["AS"]), cell(mine, "AS"), cell(reference, "SR"), cell(reference, "AS"),
                     trained])
    table = markdown_table(["variant", "paper SR", "SR", "paper AS", "AS", "Frontier SR", "Frontier AS",
                            "trained for"], rows)
    labels = [paper.ABLATION[v][0].split(" (")[0] for v in VARIANTS]
    panels = {name: [Series("paper", [paper.ABLATION[v][1][name] for v in VARIANTS]),
                     series_of(f"learned (fallback {fallback})", learned, name, note=NOT_TRAINED),
                     series_of("Frontier (reference)", frontier, name)] for name in ("SR", "AS")}
    bar_chart(plan.out_dir / "ablation.png", labels, panels, "Ablation (paper figure 6)")
    untrained = [v for v in VARIANTS if v not in checkpoints]
    notes = [
        f"learned variants run with fallback {fallback!r} (the paper enables its hybrid mechanism at test time); "
        "a variant with several training seeds pools their episodes.",
        f"not trained (no checkpoint): {', '.join(untrained)}; give --checkpoint VARIANT=PATH "
        f"or put VARIANT.pt in --checkpoint-dir." if untrained else "",
        "paper values: figure 6 as stated in section 5.3; the full model's are table 1's.",
        "Frontier columns: the Frontier baseline in each variant's world (comm strategy of the variant; "
        "Frontier does not read the pheromone).",
    ]
    sections = ["## Figure 6: ablation", table, "![ablation](ablation.png)"]
    paired = paired_against_full(summaries)
    if paired:
        sections += [f"## Paired against the full model `{FULL}`",
                     "Each trained variant minus the full model, scenario by scenario on the same scenarios "
                     "(piloc.eval.paired; the columns are those of the comparison's paired table): what taking a "
                     "mechanism away costs, and whether these scenarios can tell.",
                     markdown_table(["variant", *PAIRED_HEADERS], [[f"`{v}`", *d.cells()] for v, d in paired.items()])]
    sections += ["## Notes", "\n".join(f"- {note}" for note in notes if note)]
    settings = Settings("per variant", plan.scenarios, plan.seeds, plan.max_steps, plan.backend, plan.workers,
                        plan.quick, plan.overrides, wall)
    data = {"rows": [{"variant": v, "paper": paper.ABLATION[v][1],
                      "learned": None if mine is None else mine.to_dict(), "frontier": reference.to_dict(),
                      "paired_against_full": paired[v].to_dict() if v in paired else None}
                     for v, mine, reference in zip(VARIANTS, learned, frontier)]}
    path = write_results(plan.out_dir, "PILOC ablation", settings, sections, data)
    if log is not None:
        log(table)
        log(f"wrote {path}")
    return path


def paired_against_full(summaries: dict) -> dict:
    """Variant -> its learned policy minus the full model's, paired by scenario; empty when the full model is untrained."""
    full = summaries.get((FULL, "learned"))
    if full is None:
        return {}
    confidence = float(full.runs[0].eval["confidence"])
    return {variant: paired_difference(summaries[(variant, "learned")].runs, full.runs, confidence)
            for variant in VARIANTS if variant != FULL and (variant, "learned") in summaries}


def run(args: argparse.Namespace) -> int:
    plan = plan_from(args, "results/ablation")
    folder = Path(args.checkpoint_dir) if args.checkpoint_dir else POLICY_DIR
    checkpoints = find_checkpoints(parse_variants(args.checkpoint), folder)
    run_ablation(checkpoints, plan, args.fallback)
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("ablation", help="paper figure 6: the four variants' SR and AS",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--checkpoint", action="append", metavar="VARIANT=PATH",
                        help=f"a variant's trained policy (repeatable); variants: {', '.join(VARIANTS)}")
    parser.add_argument("--checkpoint-dir", metavar="DIR",
                        help="folder with the shipped file names (piloc-ph.pt, ...; default: the package's "
                             "piloc/policies)")
    parser.add_argument("--fallback", default="hybrid", help="fallback of the learned variants (default: hybrid)")
    parser.set_defaults(handler=run)
