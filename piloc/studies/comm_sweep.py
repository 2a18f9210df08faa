"""Beyond the paper: success and communication cost as the comm range shrinks and as links get lossy.

Two sweeps over the base experiment (default ``piloc``):

* **range**: ``comm=range`` (or any installed comm plugin, ``--comm NAME``)
  with ``world.comm_range`` from large to 0 (range 0 still links agents
  that share a cell; a plugin whose ``comm_range`` parameter defaults to
  the world's follows it);
* **loss**: ``comm=lossy`` at the world's comm range, with the link drop
  probability from 0 to 1;

plus references at the world's comm range: no communication (``comm=none``,
``world.comm_range=0``), global communication (``comm=global``) and any
installed comm plugin named with ``--compare NAME`` (repeatable). Messages and bytes are the
engine's count of map messages per episode. Runs with Frontier by default
(no checkpoint needed); ``--policy checkpoint --checkpoint PATH`` sweeps a
trained policy. Frontier's goal claims between agents use
``world.comm_range`` and are never dropped, so in the loss sweep only the
map exchange is lossy.
"""

from __future__ import annotations

import argparse

from piloc.eval.policies import POLICIES
from piloc.studies.common import Plan, add_common_arguments, check_file, plan_from
from piloc.studies.report import (
    Settings,
    cell,
    line_chart,
    markdown_table,
    series_of,
    summarize,
    write_results,
)

RANGES, QUICK_RANGES = (40.0, 20.0, 10.0, 5.0, 2.0, 0.0), (20.0, 10.0, 5.0, 0.0)
DROPS, QUICK_DROPS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0), (0.0, 0.5, 1.0)
NOTES = (
    "the paper has no such sweep; this extends its communication study.",
    "range 0 still links agents that share a cell; `comm=none` links none.",
    "messages count map messages (one per receiving agent and link per step); bytes charge each a full "
    "obstacle map plus last-seen steps (5 bytes a cell).",
    "Frontier's goal claims between agents use world.comm_range and are never dropped, so in the loss sweep "
    "only the map exchange is lossy.",
)


def parse_numbers(text: str | None, option: str, low: float, high: float) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"{option} {text!r} must be comma-separated numbers") from None
    if not values or any(not low <= v <= high for v in values):
        raise ValueError(f"{option} {text!r} must list numbers in [{low:g}, {high:g}]")
    return values


def check_comm(name: str, option: str) -> str:
    """``name`` if it is an installed comm plugin (or a configs/comm file), else a clear error."""
    from piloc.config import load_config

    load_config("piloc", [f"comm={name}"])  # raises ConfigError naming the installed plugins
    return name


def run_comm_sweep(plan: Plan, policy: str = "frontier", checkpoint: str | None = None, ranges=None, drops=None,
                   fallback: str = "none", log=print, comm: str = "range", compare=()):
    ranges = list(ranges if ranges is not None else (QUICK_RANGES if plan.quick else RANGES))
    drops = list(drops if drops is not None else (QUICK_DROPS if plan.quick else DROPS))
    references = ["none", "global", *[name for name in compare if name not in ("none", "global")]]
    job = {"policy": policy, "checkpoint": checkpoint, "eval": {"fallback": fallback}}
    jobs = []
    for value in ranges:
        jobs += plan.jobs(f"range{value:g}", {"sweep": "range", "value": value},
                          overrides=[f"comm={comm}", f"world.comm_range={value}"], **job)
    for value in drops:
        jobs += plan.jobs(f"drop{value:g}", {"sweep": "drop", "value": value},
                          overrides=["comm=lossy", f"comm.params.drop_probability={value}"], **job)
    for name in references:
        overrides = [f"comm={name}"] + (["world.comm_range=0.0"] if name == "none" else [])
        jobs += plan.jobs(name, {"sweep": "reference", "value": name}, overrides=overrides, **job)
    results, wall = plan.run(jobs, log)
    summaries = {(s.labels["sweep"], s.labels["value"]): s for s in summarize(results, ["sweep", "value"])}
    headers = ["SR", "AS", "ANTO", "messages/episode", "bytes/episode"]

    def row(first: str, summary) -> list[str]:
        return [first] + [cell(summary, name) for name in ("SR", "AS", "ANTO", "messages", "bytes")]

    reference_rows = [row(f"`comm={name}`", summaries[("reference", name)]) for name in references]
    range_rows = [row(f"{value:g}", summaries[("range", value)]) for value in ranges]
    drop_rows = [row(f"{value:g}", summaries[("drop", value)]) for value in drops]
    for sweep, values, xlabel, name in (("range", ranges, "comm range (cells)", "comm_range.png"),
                                         ("drop", drops, "link drop probability", "comm_drop.png")):
        ordered = [summaries[(sweep, v)] for v in values]
        panels = {metric: [series_of(policy, ordered, metric)] for metric in ("SR", "AS", "messages")}
        line_chart(plan.out_dir / name, values, panels, xlabel, f"{policy}: {xlabel}", reverse_x=sweep == "range")
    sections = [
        f"## Comm range (`comm={comm}`), policy {policy}", markdown_table(["range"] + headers, range_rows),
        "![range sweep](comm_range.png)",
        f"## Lossy links (`comm=lossy`, range = world.comm_range), policy {policy}",
        markdown_table(["drop probability"] + headers, drop_rows), "![loss sweep](comm_drop.png)",
        "## References (at world.comm_range)", markdown_table(["comm"] + headers, reference_rows),
        "## Notes", "\n".join(f"- {note}" for note in NOTES),
    ]
    settings = Settings(plan.experiment, plan.scenarios, plan.seeds, plan.max_steps, plan.backend, plan.workers,
                        plan.quick, plan.overrides, wall)
    data = {"rows": [s.to_dict() for s in summaries.values()], "policy": policy, "checkpoint": checkpoint}
    path = write_results(plan.out_dir, "Communication sweep", settings, sections, data)
    if log is not None:
        log(markdown_table(["range"] + headers, range_rows))
        log(markdown_table(["drop probability"] + headers, drop_rows))
        log(f"wrote {path}")
    return path


def run(args: argparse.Namespace) -> int:
    plan = plan_from(args, "results/comm-sweep")
    if args.policy == "checkpoint":
        if not args.checkpoint:
            raise ValueError("--policy checkpoint needs --checkpoint PATH")
        check_file(args.checkpoint, "--checkpoint")
    run_comm_sweep(plan, args.policy, args.checkpoint, parse_numbers(args.ranges, "--ranges", 0.0, 1e6),
                   parse_numbers(args.drops, "--drops", 0.0, 1.0), args.fallback, comm=check_comm(args.comm, "--comm"),
                   compare=[check_comm(name, "--compare") for name in args.compare or []])
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("comm-sweep", help="SR and comm cost vs comm range and link loss (beyond the paper)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--policy", choices=sorted(POLICIES), default="frontier", help="what acts (default: frontier)")
    parser.add_argument("--checkpoint", metavar="PATH", help="trained policy for --policy checkpoint")
    parser.add_argument("--fallback", default="none", help="fallback planner (default: none)")
    parser.add_argument("--ranges", help="comm ranges, comma-separated (default: 40,20,10,5,2,0; --quick: 20,10,5,0)")
    parser.add_argument("--comm", default="range", help="the comm plugin the range sweep runs (default: range)")
    parser.add_argument("--compare", action="append", metavar="NAME",
                        help="another installed comm plugin as a reference row (repeatable), e.g. --compare gossip")
    parser.add_argument("--drops", help="drop probabilities, comma-separated (default: 0,.2,.4,.6,.8,1; "
                                        "--quick: 0,.5,1)")
    parser.set_defaults(handler=run)
