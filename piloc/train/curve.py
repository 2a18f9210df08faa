"""The training curve of a run folder as a PNG: return, success rate and curriculum limit."""

from __future__ import annotations

import csv
from pathlib import Path


def read_metrics(run_dir) -> dict[str, list[float]]:
    """Columns of ``run_dir/metrics.csv`` as float lists (blank cells become NaN)."""
    with open(Path(run_dir) / "metrics.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise ValueError(f"{run_dir}/metrics.csv has no rows yet")
    return {key: [float(row[key]) if row[key] not in ("", None) else float("nan") for row in rows] for key in rows[0]}


def plot_training_curve(run_dir, out_path, smooth: int = 20) -> Path:
    """Write three panels over agent-steps: mean episode return, success rate, curriculum limit.

    Return and success are averaged over a trailing window of ``smooth``
    updates (each update's value is the mean over the episodes it ended).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = read_metrics(run_dir)
    steps = [s / 1e6 for s in metrics["agent_steps"]]

    def trailing_mean(values):
        out = []
        for i in range(len(values)):
            window = [v for v in values[max(0, i - smooth + 1): i + 1] if v == v]
            out.append(sum(window) / len(window) if window else float("nan"))
        return out

    figure, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    panels = [
        ("episode_return", "team return per episode", trailing_mean(metrics["episode_return"])),
        ("success_rate", "success rate (all targets found)", trailing_mean(metrics["success_rate"])),
        ("curriculum_limit", "curriculum step limit", metrics["curriculum_limit"]),
    ]
    for axis, (_, title, values) in zip(axes, panels):
        axis.plot(steps, values)
        axis.set_title(title)
        axis.set_xlabel("agent-steps (millions)")
        axis.grid(alpha=0.3)
    minutes = metrics["wall_time"][-1] / 60
    figure.suptitle(f"{Path(run_dir).name}: {metrics['agent_steps'][-1] / 1e6:.2f} M agent-steps in {minutes:.0f} min")
    figure.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out_path, dpi=110)
    plt.close(figure)
    return out_path
