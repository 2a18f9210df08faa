"""The ``piloc`` command line: one module per command group, each with ``add_commands(subparsers)``.

=====================  ==========================================================
module                 commands
=====================  ==========================================================
``cli.main_job``       ``piloc main``
``cli.config``         ``piloc plugins``, ``piloc config show|list``
``cli.maps``           ``piloc maps ...``
``cli.train``          ``piloc train``, ``piloc train-curve``, ``piloc ship-policy``,
                       ``piloc convert-file``, ``piloc verify-file``
``cli.eval``           ``piloc eval``, ``piloc render``
``cli.experiment``     ``piloc experiment comparison|ablation|scalability|comm-sweep``,
                       ``piloc docs-figures``
``cli.sweep``          ``piloc sweep``
``cli.render``         ``piloc render-env``
``cli.bench``          ``piloc bench sim|clients|train|quality|grid|sweep``
=====================  ==========================================================
"""

from __future__ import annotations

import argparse
import sys

from piloc.cli import (
    bench,
    config,
    eval,
    experiment,
    main_job,
    maps,
    render,
    sweep,
    train,
)

# The command groups, in the order ``piloc --help`` lists them.
COMMAND_GROUPS = (main_job, config, maps, train, sweep, eval, experiment, render, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="piloc", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for group in COMMAND_GROUPS:
        group.add_commands(subparsers)
    return parser


def _verbatim_tail(argv: list[str], words: tuple[str, ...]) -> list[str]:
    """Everything after the command words ``words`` in ``argv``, in its order."""
    for start in range(len(argv) - len(words) + 1):
        if tuple(argv[start:start + len(words)]) == words:
            return argv[start + len(words):]
    raise ValueError(f"command words {' '.join(words)} not found in {argv}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args, extra = parser.parse_known_args(argv)
    passthrough = getattr(args, "passthrough", None)
    if passthrough:
        # Commands that forward their arguments verbatim get them in the order
        # they were typed: argparse would split options from the values after them.
        args.overrides = _verbatim_tail(argv, passthrough)
    elif extra:
        # Overrides may follow options (``piloc train piloc --run-dir r train=tiny``);
        # commands that take them say so with ``overrides``.
        words = next((name for name in ("overrides", "config") if isinstance(getattr(args, name, None), list)), None)
        if words is None or any(word.startswith("-") for word in extra):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        setattr(args, words, getattr(args, words) + extra)
    try:
        return int(args.handler(args) or 0)
    except (ValueError, FileNotFoundError, RuntimeError) as error:
        # User errors get one clear line, not a traceback.
        print(f"piloc {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
