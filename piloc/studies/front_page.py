"""The docs' pictures and headline table, made from the shipped files: ``piloc docs-figures``.

Writes into ``out_dir`` (default ``docs/assets``). ``docs/index.md`` shows
the first three, ``docs/how-to/evaluate.md`` the figures:

* ``episode.gif``: the shipped PILOC policy with the hybrid fallback playing
  one test scenario (annotated frames, :mod:`piloc.pictures.annotate`);
* ``comparison.png`` and ``headline-table.md``: the comparison of every
  shipped method, Frontier, random and the omniscient reference on the
  test scenarios of seed 0 (the main job's protocol), the table with the
  command and date that made it;
* ``ablation.png`` (paper figure 6: SR and AS per variant, bars beside the
  paper's) and ``scalability.png`` (paper figure 7: SR and AS over team
  size) from the shipped policies, on the same scenarios;
* ``training-curve.png``: the shipped PILOC policy's training curve
  (return, training success, validation SR and AS over wall-clock minutes,
  curriculum limit).

Nothing here is drawn by hand: rerun the command after shipping a policy.
"""

from __future__ import annotations

import datetime
import re
import shutil
import tempfile
from pathlib import Path

ASSETS = ("episode.gif", "comparison.png", "headline-table.md", "ablation.png", "scalability.png",
          "training-curve.png")
#: The scenario the GIF plays (of seed 0's draw): one where the policy's search is easy to follow.
EPISODE_SCENARIO = 3


#: The comparison's columns the front page keeps (the full table is in the evaluation how-to).
COLUMNS = ("method", "SR", "paper SR", "AS", "paper AS", "trained for")


def table_section(results_md: str, columns=COLUMNS) -> str:
    """The comparison table from a comparison's ``results.md``, cut to ``columns`` (header, rule and rows).

    Raises:
        ValueError: when the text holds no ``## Table 1`` section with a table, or lacks a column.
    """
    match = re.search(r"## Table 1[^\n]*\n+((?:\|[^\n]*\n)+)", results_md)
    if match is None:
        raise ValueError("results.md has no '## Table 1' section followed by a table")
    rows = [[cell.strip() for cell in line.strip().strip("|").split("|")] for line in match.group(1).splitlines()]
    header = rows[0]
    missing = [name for name in columns if name not in header]
    if missing:
        raise ValueError(f"the comparison table has no column {missing[0]!r}; it has {header}")
    keep = [header.index(name) for name in columns]
    lines = ["| " + " | ".join(row[i] for i in keep) + " |" for row in [header] + rows[2:]]
    return "\n".join([lines[0], "|" + "---|" * len(keep), *lines[1:]]) + "\n"


def write_front_page(out_dir="docs/assets", scenarios: int = 250, workers: int = 2, scale: int = 4,
                     log=print) -> list[Path]:
    """Make the files of the module doc in ``out_dir``; returns their paths (in :data:`ASSETS` order)."""
    import torch

    from piloc.cli.eval import record_scenario
    from piloc.config import load_config
    from piloc.eval.config import eval_config
    from piloc.eval.policies import CheckpointPolicy
    from piloc.pictures.render import save_gif
    from piloc.studies import shipped
    from piloc.studies.ablation import find_checkpoints, run_ablation
    from piloc.studies.common import POLICY_DIR, Plan
    from piloc.studies.comparison import baselines, run_comparison, shipped_methods
    from piloc.studies.scalability import AGENTS, run_scalability

    if scenarios < 1:
        raise ValueError(f"scenarios={scenarios} is not allowed; give at least 1")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy_path = POLICY_DIR / "piloc.pt"
    if not policy_path.is_file():
        raise FileNotFoundError(f"{policy_path} is not shipped; the front page shows the shipped PILOC policy")

    config = load_config("piloc")
    settings = eval_config(config, fallback="hybrid", seed=0)
    policy = CheckpointPolicy(str(policy_path), name="PILOC + hybrid", seed=settings.seed)
    frames, summary = record_scenario(config, policy, settings, EPISODE_SCENARIO, scale)
    episode = save_gif(frames, out / "episode.gif", fps=8.0)
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as scratch:
        plan = Plan(out_dir=Path(scratch), seeds=[0], scenarios=scenarios, workers=workers)
        results_md = run_comparison(shipped_methods() + baselines(), plan, log=log)
        table = table_section(results_md.read_text(encoding="utf-8"))
        shutil.copyfile(Path(scratch) / "comparison.png", out / "comparison.png")
    with tempfile.TemporaryDirectory() as scratch:
        run_ablation(find_checkpoints({}, POLICY_DIR), Plan(out_dir=Path(scratch), seeds=[0], scenarios=scenarios,
                                                           workers=workers), log=log)
        shutil.copyfile(Path(scratch) / "ablation.png", out / "ablation.png")
    with tempfile.TemporaryDirectory() as scratch:
        trained = {count: path for count, stem in shipped.SCALABILITY.items()
                   for path in shipped.existing([stem], POLICY_DIR)}
        run_scalability(str(policy_path), Plan(out_dir=Path(scratch), seeds=[0], scenarios=scenarios,
                                               workers=workers), AGENTS, "hybrid", trained, log=log)
        shutil.copyfile(Path(scratch) / "scalability.png", out / "scalability.png")
    shutil.copyfile(POLICY_DIR / "piloc-training-curve.png", out / "training-curve.png")
    stamp = datetime.date.today().isoformat()
    header = (f"Made by `piloc docs-figures --scenarios {scenarios}` on {stamp}: {scenarios} test scenarios of "
              "seed 0, every shipped method with the fallback off and on, the baselines and the omniscient "
              "reference; 95% intervals in brackets.\n\n")
    (out / "headline-table.md").write_text(header + table, encoding="utf-8")
    if log is not None:
        log(f"wrote {episode} ({summary['steps']} steps, {summary['targets_found']} targets) and "
            + ", ".join(str(out / name) for name in ASSETS[1:]))
    return [out / name for name in ASSETS]
