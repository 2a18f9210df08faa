"""``piloc experiment paired DIR...``: rows of results folders against a reference row, scenario by scenario.

Every experiment command writes each evaluation it ran into its results
folder (``runs/<key>/results.json``, with the episodes and the row's label).
This command reads one or more such folders, pools the evaluations of each
row across them, so that a comparison on eval seeds 0-3 and another on
seeds 4-11 become one row over both, and compares every row with the
reference row on the scenarios both played (:mod:`piloc.eval.paired`). A
row is the comparison's method label, or for the other experiments their
labels joined, such as ``piloc-ph learned`` for the ablation::

    piloc experiment comparison --seeds 4 --out results/a
    piloc experiment comparison --first-seed 4 --seeds 8 --out results/b
    piloc experiment paired results/a results/b --reference Frontier

No evaluation is rerun. The same evaluation (row, training seed and eval
seed) found in two folders is refused rather than counted twice.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from piloc.eval.paired import HEADERS, paired_difference
from piloc.eval.runner import EvalResult
from piloc.studies.report import markdown_table

#: Labels that tell an evaluation's seed or folder, not its row.
NOT_ROW_LABELS = ("seed", "train_seed", "key")


def row_name(labels: dict) -> str:
    """An evaluation's row: the comparison's ``method`` label, else its other labels joined ("piloc-ph learned")."""
    if "method" in labels:
        return str(labels["method"])
    return " ".join(str(value) for key, value in labels.items() if key not in NOT_ROW_LABELS)


def read_runs(folders) -> dict[str, list[EvalResult]]:
    """Row label -> the evaluations of that row in ``folders`` (each a results folder with ``runs/*/results.json``).

    Raises:
        FileNotFoundError: a folder holds no evaluation.
        ValueError: an evaluation has no row label, or the same one is in two places.
    """
    rows: dict[str, list[EvalResult]] = {}
    seen: dict[tuple[str, str], Path] = {}
    for folder in folders:
        files = sorted(Path(folder).glob("runs/*/results.json"))
        if not files:
            raise FileNotFoundError(f"{folder} holds no runs/*/results.json: give the --out folder of a "
                                    "piloc experiment command")
        for path in files:
            result = EvalResult.from_dict(json.loads(path.read_text()))
            label = row_name(result.labels)
            if not label:
                raise ValueError(f"{path} has no row labels: it was not written by a piloc experiment command")
            # Within a row, the run's key tells its training seed and eval seed apart (piloc-t2-s5).
            which = (label, result.labels.get("key", path.parent.name))
            if which in seen:
                raise ValueError(f"{path} and {seen[which]} are the same evaluation ({which[1]}: row {label!r}, "
                                 f"eval seed {result.eval['seed']}): give each eval seed of a row once")
            seen[which] = path
            rows.setdefault(label, []).append(result)
    return rows


def paired_table(rows: dict[str, list[EvalResult]], reference: str) -> str:
    """The markdown table of every row but ``reference`` against it."""
    if reference not in rows:
        raise ValueError(f"no row {reference!r} in these folders; their rows are: {', '.join(rows)}")
    against = rows[reference]
    confidence = float(against[0].eval["confidence"])
    lines = []
    for label, results in rows.items():
        if label != reference:
            lines.append([label, str(len(results)), *paired_difference(results, against, confidence).cells()])
    return markdown_table(["row", "evaluations", *HEADERS], lines)


def run(args: argparse.Namespace) -> int:
    rows = read_runs(args.folders)
    table = paired_table(rows, args.reference)
    seeds = sorted({result.eval["seed"] for result in rows[args.reference]})
    print(f"Against {args.reference} (eval seeds {', '.join(map(str, seeds))}), scenario by scenario:")
    print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(f"Against {args.reference}, eval seeds {seeds}:\n\n{table}\n")
        print(f"wrote {args.out}")
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("paired", help="rows of results folders against a reference row, scenario by "
                                                  "scenario (no evaluation rerun)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", metavar="DIR", help="results folders (--out of an experiment command)")
    parser.add_argument("--reference", default="Frontier", help="the row to compare with (default: Frontier)")
    parser.add_argument("--out", metavar="FILE", help="also write the table to this markdown file")
    parser.set_defaults(handler=run)
