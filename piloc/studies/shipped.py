"""The shipped policies: which file in ``piloc/policies`` stands for which row of the paper's tables.

Every shipped policy ``NAME.pt`` comes with ``NAME.yaml`` (the resolved
experiment config of its training run), ``NAME-metrics.csv`` (the run's
per-update metrics) and ``NAME-training-curve.png``; ``piloc/policies/README.md``
gives each one's command, wall time and evaluation. A folder of the same
layout (``--checkpoint-dir``) can stand in for the package's.

* comparison (paper table 1): method label -> files, one per training seed;
* ablation (paper figure 6): variant (experiment config name) -> files, all
  trained for one budget;
* scalability (paper figure 7): team size -> the file trained for it (the
  2-agent policy is also run at every size).
"""

from __future__ import annotations

from pathlib import Path

from piloc.studies.common import POLICY_DIR

#: Table 1 rows: label -> file stems, one per training seed (the first is the headline seed).
COMPARISON = {
    "PILOC": ("piloc", "piloc-seed2", "piloc-seed3"),
    "PILOC (paper model)": ("piloc-paper",),
    "IPPO": ("ippo",),
    "MASAC": ("masac",),
    "QMIX": ("qmix",),
}
#: The paper row each label is compared with (the paper model is the paper's PILOC).
PAPER_ROW = {"PILOC (paper model)": "PILOC"}
#: Figure 6 variants -> file stems, one per training seed. Every variant, the
#: full model included, is trained for the same budget, so that the figure
#: compares mechanisms and not training time; ``piloc-ablation`` is the full
#: model at that budget (table 1's PILOC trained longer), with two more seeds.
ABLATION = {
    "piloc-com-ph": ("piloc-com-ph",),
    "piloc-ph": ("piloc-ph",),
    "piloc-com": ("piloc-com",),
    "piloc": ("piloc-ablation", "piloc-ablation-seed2", "piloc-ablation-seed3"),
}
#: Figure 7: team size -> the file stem of the policy trained with that many agents.
SCALABILITY = {2: "piloc", 3: "piloc-3agents", 4: "piloc-4agents", 5: "piloc-5agents"}


def existing(stems, folder: Path | None = None) -> list[str]:
    """Paths of the ``folder/STEM.pt`` files that exist (default folder: the package's policies), in order."""
    folder = Path(folder) if folder is not None else POLICY_DIR
    return [str(folder / f"{stem}.pt") for stem in stems if (folder / f"{stem}.pt").is_file()]


def all_stems() -> list[str]:
    """Every file stem named above, once, in table order."""
    stems = [stem for group in (*COMPARISON.values(), *ABLATION.values()) for stem in group]
    stems += list(SCALABILITY.values())
    return list(dict.fromkeys(stems))


def training_record(policy_path) -> dict | None:
    """How long a policy file was trained: ``{"update", "agent_steps", "minutes"}``, or None when unknown.

    The policy file records the update it was saved at (``network.update``);
    the run's per-update metrics give that update's agent-steps and wall
    time. They are read from ``STEM-metrics.csv`` beside a shipped policy, or
    from ``metrics.csv`` in a run folder.
    """
    import csv

    from piloc.train.checkpoints import load_verified

    path = Path(policy_path)
    try:
        update = load_verified(path)["network"].get("update")
    except (OSError, ValueError, KeyError, AttributeError):  # an unreadable file is reported by the evaluation itself
        return None
    for metrics in (path.with_name(f"{path.stem}-metrics.csv"), path.with_name("metrics.csv")):
        if update is None or not metrics.is_file():
            continue
        with metrics.open(newline="") as handle:
            for row in csv.DictReader(handle):
                if row.get("update") == str(update):
                    return {"update": int(update), "agent_steps": int(float(row["agent_steps"])),
                            "minutes": float(row["wall_time"]) / 60.0}
    return None


def first_stage(policy_path) -> str:
    """The ``train.init_from`` a policy file's run started from ("" for a run from scratch, or when unknown).

    Read from ``STEM.yaml`` beside a shipped policy, or ``config.yaml`` in a run folder.
    """
    from omegaconf import OmegaConf

    path = Path(policy_path)
    for config in (path.with_name(f"{path.stem}.yaml"), path.with_name("config.yaml")):
        if config.is_file():
            return str(OmegaConf.select(OmegaConf.load(config), "train.init_from", default="") or "")
    return ""


def describe_training(paths) -> str:
    """A table cell for the training budget of one or more policy files: ``"2.79M steps, 25 min"`` each.

    A file whose run started from another file's weights (``train.init_from``,
    a second stage) says so, ``"0.16M steps, 2 min after piloc.pt"``: its own
    run's budget leaves out the first stage's.
    """
    cells = []
    for path in paths:
        record = training_record(path)
        cell = "unknown" if record is None else f"{record['agent_steps'] / 1e6:.2f}M steps, {record['minutes']:.0f} min"
        start = first_stage(path)
        cells.append(f"{cell} after {Path(start).name}" if start else cell)
    return "; ".join(cells) if cells else "—"
