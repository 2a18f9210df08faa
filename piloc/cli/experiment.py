"""``piloc experiment comparison|ablation|scalability|comm-sweep|paired``: the paper's experiments, a comm sweep, paired differences.

Each writes a results folder (``results.md`` with the paper's numbers
beside ours, ``results.json``, PNG plots, and every run under ``runs/``).
"""

from __future__ import annotations

import argparse

from piloc.studies import ablation, comm_sweep, comparison, paired, scalability

#: Study modules, each with ``add_command(subparsers)``, in help order.
EXPERIMENTS = (comparison, ablation, scalability, comm_sweep, paired)


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``piloc experiment ...`` to the top-level ``subparsers``."""
    parser = subparsers.add_parser("experiment", help="run a paper experiment (comparison, ablation, scalability) "
                                                      "or the comm sweep, writing results.md and plots; or pair "
                                                      "rows of results folders (paired)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    experiments = parser.add_subparsers(dest="experiment_name", metavar="EXPERIMENT")
    experiments.required = True
    for study in EXPERIMENTS:
        study.add_command(experiments)
    figures = subparsers.add_parser("docs-figures", help="the docs front page's episode GIF, comparison chart and "
                                                         "table, made from the shipped policies")
    figures.add_argument("--out", default="docs/assets", help="folder to write (default: docs/assets)")
    figures.add_argument("--scenarios", type=int, default=250, help="test scenarios per method (default: 250)")
    figures.add_argument("--workers", type=int, default=2, help="evaluations at once (default: 2)")
    figures.set_defaults(handler=_docs_figures)


def _docs_figures(args: argparse.Namespace) -> int:
    from piloc.studies.front_page import write_front_page

    write_front_page(args.out, args.scenarios, args.workers)
    return 0
