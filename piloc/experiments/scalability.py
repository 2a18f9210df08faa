"""Figure 7 of the paper: success rate and average steps as the team grows from 2 to 5 agents.

The learned policy (``--checkpoint PATH``, default the shipped
``piloc/policies/piloc.pt``) is one shared actor, so it runs any team size;
without a checkpoint the learned column says "not trained". The Frontier
baseline runs at every size beside it.
"""

from __future__ import annotations

import argparse

from piloc.experiments import paper
from piloc.experiments.common import POLICY_DIR, Plan, add_common_arguments, check_file, plan_from
from piloc.experiments.report import (NOT_TRAINED, Series, Settings, cell, line_chart, markdown_table, paper_cell,
                                      series_of, summarize, write_results)

AGENTS = (2, 3, 4, 5)


def parse_agents(text: str) -> list[int]:
    try:
        counts = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--agents {text!r} must be a comma-separated list of integers, e.g. 2,3,4,5") from None
    if not counts or any(count < 1 for count in counts):
        raise ValueError(f"--agents {text!r} must list team sizes >= 1")
    return counts


def run_scalability(checkpoint: str | None, plan: Plan, agents=AGENTS, fallback: str = "hybrid", log=print):
    jobs = []
    for count in agents:
        if checkpoint:
            jobs += plan.jobs(f"agents{count}-learned", {"agents": count, "policy": "learned"}, policy="checkpoint",
                              checkpoint=checkpoint, eval={"n_agents": count, "fallback": fallback})
        jobs += plan.jobs(f"agents{count}-frontier", {"agents": count, "policy": "frontier"}, policy="frontier",
                          eval={"n_agents": count, "fallback": "none"})
    results, wall = plan.run(jobs, log)
    summaries = {(s.labels["agents"], s.labels["policy"]): s for s in summarize(results, ["agents", "policy"])}
    learned = [summaries.get((count, "learned")) for count in agents]
    frontier = [summaries[(count, "frontier")] for count in agents]
    rows = []
    for count, mine, reference in zip(agents, learned, frontier):
        reported = paper.SCALABILITY.get(count, {})
        rows.append([str(count), paper_cell("SR", reported.get("SR")), cell(mine, "SR"), cell(reference, "SR"),
                     paper_cell("AS", reported.get("AS")), cell(mine, "AS"), cell(reference, "AS")])
    table = markdown_table(["agents", "paper SR", "SR", "Frontier SR", "paper AS", "AS", "Frontier AS"], rows)
    panels = {name: [series_of(f"learned (fallback {fallback})", learned, name),
                     series_of("Frontier", frontier, name),
                     Series("paper", [paper.SCALABILITY.get(c, {}).get(name) for c in agents], note="paper")]
              for name in ("SR", "AS")}
    line_chart(plan.out_dir / "scalability.png", list(agents), panels, "agents", "Scalability (paper figure 7)")
    notes = [
        f"learned policy: {checkpoint}, fallback {fallback!r}." if checkpoint else
        f"learned policy: {NOT_TRAINED} (no --checkpoint and no {POLICY_DIR / 'piloc.pt'}); Frontier only.",
        "paper values: section 5.4 states 100% SR from 4 agents and AS falling from 123.51 (2 agents) to 59.01 "
        "(5 agents); other points are not given (table 1 reports AS 129.08 for 2 agents).",
    ]
    sections = ["## Figure 7: scalability", table, "![scalability](scalability.png)",
                "## Notes", "\n".join(f"- {note}" for note in notes)]
    settings = Settings(plan.experiment, plan.scenarios, plan.seeds, plan.max_steps, plan.backend, plan.workers,
                        plan.quick, plan.overrides, wall)
    data = {"rows": [{"agents": c, "paper": paper.SCALABILITY.get(c, {}),
                      "learned": None if mine is None else mine.to_dict(), "frontier": reference.to_dict()}
                     for c, mine, reference in zip(agents, learned, frontier)]}
    path = write_results(plan.out_dir, "PILOC scalability", settings, sections, data)
    if log is not None:
        log(table)
        log(f"wrote {path}")
    return path


def run(args: argparse.Namespace) -> int:
    plan = plan_from(args, "results/scalability")
    checkpoint = args.checkpoint
    if checkpoint:
        check_file(checkpoint, "--checkpoint")
    elif (POLICY_DIR / "piloc.pt").is_file():
        checkpoint = str(POLICY_DIR / "piloc.pt")
    run_scalability(checkpoint, plan, parse_agents(args.agents), args.fallback)
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("scalability", help="paper figure 7: SR and AS for 2 to 5 agents",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--checkpoint", metavar="PATH", help="trained policy (default: piloc/policies/piloc.pt if present)")
    parser.add_argument("--agents", default="2,3,4,5", help="team sizes, comma-separated (default: 2,3,4,5)")
    parser.add_argument("--fallback", default="hybrid", help="fallback of the learned policy (default: hybrid)")
    parser.set_defaults(handler=run)
