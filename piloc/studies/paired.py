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

No evaluation is rerun. An exact copy of an evaluation (the same row, eval
seed and episodes, such as Frontier beside two comparisons) is counted once.
A row that shares no scenario with the reference gets dashes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from piloc.eval.paired import HEADERS, UNPAIRED_CELLS, NoSharedScenarios, paired_difference, scenario_keys
from piloc.eval.runner import EvalResult
from piloc.studies.report import markdown_table

#: Labels that tell an evaluation's seed or folder, not its row.
NOT_ROW_LABELS = ("seed", "train_seed", "key")


def row_name(labels: dict) -> str:
    """An evaluation's row: the comparison's ``method`` label, else its other labels joined ("piloc-ph learned")."""
    if "method" in labels:
        return str(labels["method"])
    return " ".join(str(value) for key, value in labels.items() if key not in NOT_ROW_LABELS)


def read_runs(folders) -> tuple[dict[str, list[EvalResult]], int]:
    """The evaluations in ``folders`` (results folders with ``runs/*/results.json``) by row, and the copies left out.

    An exact copy (the same row and eval seed with the very same episodes: the
    same folder given twice, or one policy file evaluated in two folders, such
    as Frontier beside two different comparisons) is counted once; anything
    else is pooled into its row.

    Returns:
        (row label -> its evaluations, how many copies were left out).
    Raises:
        FileNotFoundError: a folder holds no evaluation.
        ValueError: a file is not an evaluation an experiment command wrote.
    """
    rows: dict[str, list[EvalResult]] = {}
    kept: set[tuple] = set()
    copies = 0
    for folder in folders:
        files = sorted(Path(folder).glob("runs/*/results.json"))
        if not files:
            raise FileNotFoundError(f"{folder} holds no runs/*/results.json: give the --out folder of a "
                                    "piloc experiment command")
        for path in files:
            result = read_result(path)
            label = row_name(result.labels)
            if not label:
                raise ValueError(f"{path} has no row labels: it was not written by a piloc experiment command")
            fingerprint = (label, result.eval["seed"], tuple(scenario_keys(result)),
                           tuple(map(bool, result.episodes["success"])), tuple(map(int, result.episodes["steps"])))
            if fingerprint in kept:
                copies += 1
                continue
            kept.add(fingerprint)
            rows.setdefault(label, []).append(result)
    return rows, copies


def read_result(path: Path) -> EvalResult:
    """One evaluation's ``results.json``, with an error that names the file when it is not one."""
    try:
        return EvalResult.from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise ValueError(f"{path} is not an evaluation's results.json ({type(error).__name__}: {error}); "
                         "give the --out folders of piloc experiment commands") from error


def paired_table(rows: dict[str, list[EvalResult]], reference: str) -> str:
    """The markdown table of every row but ``reference`` against it; a row with no scenario in common gets dashes."""
    if reference not in rows:
        raise ValueError(f"no row {reference!r} in these folders; their rows are: {', '.join(rows)}")
    against = rows[reference]
    confidence = float(against[0].eval["confidence"])
    lines = []
    for label, results in rows.items():
        if label == reference:
            continue
        try:
            cells = paired_difference(results, against, confidence).cells()
        except NoSharedScenarios:
            cells = list(UNPAIRED_CELLS)
        lines.append([label, str(len(results)), *cells])
    return markdown_table(["row", "evaluations", *HEADERS], lines)


def run(args: argparse.Namespace) -> int:
    rows, copies = read_runs(args.folders)
    table = paired_table(rows, args.reference)
    seeds = sorted({result.eval["seed"] for result in rows[args.reference]})
    print(f"Against {args.reference} (eval seeds {', '.join(map(str, seeds))}), scenario by scenario:")
    print(table)
    if copies:
        print(f"left out {copies} exact copies of evaluations already read (same row, eval seed and episodes)")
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
