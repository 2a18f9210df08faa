"""``piloc main``: the README's main job."""

from __future__ import annotations


def run(args) -> int:
    from piloc.studies.comparison import main_job

    return main_job(quick=not args.full, out_dir=args.out)


def add_commands(subparsers) -> None:
    main = subparsers.add_parser("main", help="the main job: the paper comparison on the shipped maps and policy")
    main.add_argument("--out", default="results/main", help="results folder")
    main.add_argument("--full", action="store_true", help="3 seeds per method instead of 1 (250 scenarios each either way)")
    main.set_defaults(handler=run)
