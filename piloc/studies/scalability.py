"""Figure 7 of the paper: success rate and average steps as the team grows from 2 to 5 agents.

Two learned columns per team size: the 2-agent policy (``--checkpoint
PATH``, default the shipped ``piloc/policies/piloc.pt``) run with that many
agents (one shared actor runs any team size), and the policy trained with
that many agents (``piloc-3agents.pt`` ... in ``--checkpoint-dir``, default
the shipped ones; ``--trained N=PATH`` names others). A missing one says
"not trained". The Frontier baseline runs at every size beside them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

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
    cell,
    line_chart,
    markdown_table,
    paper_cell,
    series_of,
    summarize,
    write_results,
)

AGENTS = (2, 3, 4, 5)


def parse_agents(text: str) -> list[int]:
    try:
        counts = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--agents {text!r} must be a comma-separated list of integers, e.g. 2,3,4,5") from None
    if not counts or any(count < 1 for count in counts):
        raise ValueError(f"--agents {text!r} must list team sizes >= 1")
    return counts


def parse_trained(values: list[str] | None) -> dict[int, str]:
    """``["3=PATH", ...]`` -> ``{3: PATH}``."""
    trained = {}
    for value in values or []:
        count, sep, path = value.partition("=")
        if not sep or not count.isdigit() or not path:
            raise ValueError(f"--trained {value!r} must look like AGENTS=PATH, e.g. 3=runs/three/policy.pt")
        trained[int(count)] = check_file(path, f"--trained {count}")
    return trained


def run_scalability(checkpoint: str | None, plan: Plan, agents=AGENTS, fallback: str = "hybrid",
                    trained: dict[int, str] | None = None, log=print):
    trained = dict(trained or {})
    jobs = []
    for count in agents:
        if checkpoint:
            jobs += plan.jobs(f"agents{count}-learned", {"agents": count, "policy": "learned"}, policy="checkpoint",
                              checkpoint=checkpoint, eval={"n_agents": count, "fallback": fallback})
        if count in trained and trained[count] != checkpoint:
            jobs += plan.jobs(f"agents{count}-trained", {"agents": count, "policy": "trained"}, policy="checkpoint",
                              checkpoint=trained[count], eval={"n_agents": count, "fallback": fallback})
        jobs += plan.jobs(f"agents{count}-frontier", {"agents": count, "policy": "frontier"}, policy="frontier",
                          eval={"n_agents": count, "fallback": "none"})
    results, wall = plan.run(jobs, log)
    summaries = {(s.labels["agents"], s.labels["policy"]): s for s in summarize(results, ["agents", "policy"])}
    learned = [summaries.get((count, "learned")) for count in agents]
    # The 2-agent policy is the one trained for 2 agents.
    own = [summaries.get((count, "trained")) or (summaries.get((count, "learned")) if trained.get(count) == checkpoint
                                                 else None) for count in agents]
    frontier = [summaries[(count, "frontier")] for count in agents]
    rows = []
    for count, mine, theirs, reference in zip(agents, learned, own, frontier):
        reported = paper.SCALABILITY.get(count, {})
        rows.append([str(count), paper_cell("SR", reported.get("SR")), cell(mine, "SR"), cell(theirs, "SR"),
                     cell(reference, "SR"), paper_cell("AS", reported.get("AS")), cell(mine, "AS"),
                     cell(theirs, "AS"), cell(reference, "AS"),
                     shipped.describe_training([trained[count]]) if count in trained else NOT_TRAINED])
    table = markdown_table(["agents", "paper SR", "SR, 2-agent policy", "SR, trained for N", "Frontier SR",
                            "paper AS", "AS, 2-agent policy", "AS, trained for N", "Frontier AS",
                            "policy for N trained for"], rows)
    panels = {name: [series_of(f"2-agent policy (fallback {fallback})", learned, name),
                     series_of(f"trained for N agents (fallback {fallback})", own, name),
                     series_of("Frontier", frontier, name),
                     Series("paper", [paper.SCALABILITY.get(c, {}).get(name) for c in agents], note="paper")]
              for name in ("SR", "AS")}
    line_chart(plan.out_dir / "scalability.png", list(agents), panels, "agents", "Scalability (paper figure 7)")
    untrained = [str(c) for c, s in zip(agents, own) if s is None]
    notes = [
        f"2-agent policy: {checkpoint}, fallback {fallback!r}, run with N agents." if checkpoint else
        f"2-agent policy: {NOT_TRAINED} (no --checkpoint and no {POLICY_DIR / 'piloc.pt'}).",
        "trained for N: " + ", ".join(f"{c} agents {trained[c]}" for c in agents if c in trained)
        if trained else "",
        f"no policy trained for {', '.join(untrained)} agents (--trained N=PATH or --checkpoint-dir)."
        if untrained else "",
        "'policy for N trained for': agent-steps and wall minutes of the N-agent policy's training, from its run's "
        "metrics (the policies trained for 3-5 agents have a shorter budget than the 2-agent headline policy).",
        "paper values: section 5.4 states 100% SR from 4 agents and AS falling from 123.51 (2 agents) to 59.01 "
        "(5 agents); other points are not given (table 1 reports AS 129.08 for 2 agents).",
    ]
    sections = ["## Figure 7: scalability", table, "![scalability](scalability.png)",
                "## Notes", "\n".join(f"- {note}" for note in notes if note)]
    settings = Settings(plan.experiment, plan.scenarios, plan.seeds, plan.max_steps, plan.backend, plan.workers,
                        plan.quick, plan.overrides, wall)
    data = {"rows": [{"agents": c, "paper": paper.SCALABILITY.get(c, {}),
                      "learned": None if mine is None else mine.to_dict(),
                      "trained_for_n": None if theirs is None else theirs.to_dict(), "frontier": reference.to_dict()}
                     for c, mine, theirs, reference in zip(agents, learned, own, frontier)]}
    path = write_results(plan.out_dir, "PILOC scalability", settings, sections, data)
    if log is not None:
        log(table)
        log(f"wrote {path}")
    return path


def run(args: argparse.Namespace) -> int:
    plan = plan_from(args, "results/scalability")
    folder = Path(args.checkpoint_dir) if args.checkpoint_dir else POLICY_DIR
    checkpoint = args.checkpoint
    if checkpoint:
        check_file(checkpoint, "--checkpoint")
    elif (folder / "piloc.pt").is_file():
        checkpoint = str(folder / "piloc.pt")
    trained = {count: path for count, stem in shipped.SCALABILITY.items()
               for path in shipped.existing([stem], folder)}
    if checkpoint:
        trained[2] = checkpoint
    trained.update(parse_trained(args.trained))
    run_scalability(checkpoint, plan, parse_agents(args.agents), args.fallback, trained)
    return 0


def add_command(subparsers) -> None:
    parser = subparsers.add_parser("scalability", help="paper figure 7: SR and AS for 2 to 5 agents",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--checkpoint", metavar="PATH",
                        help="the 2-agent policy (default: piloc.pt in --checkpoint-dir)")
    parser.add_argument("--trained", action="append", metavar="AGENTS=PATH",
                        help="a policy trained with that many agents (repeatable), e.g. 3=runs/three/policy.pt")
    parser.add_argument("--checkpoint-dir", metavar="DIR",
                        help="folder with the shipped file names (piloc.pt, piloc-3agents.pt, ...; default: the "
                             "package's piloc/policies)")
    parser.add_argument("--agents", default="2,3,4,5", help="team sizes, comma-separated (default: 2,3,4,5)")
    parser.add_argument("--fallback", default="hybrid", help="fallback of the learned policy (default: hybrid)")
    parser.set_defaults(handler=run)
