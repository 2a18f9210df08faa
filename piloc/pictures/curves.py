"""The training curve of a run folder as a PNG: return, success, validation over wall-clock time, curriculum."""

from __future__ import annotations

import csv
from pathlib import Path


def read_metrics(run_dir) -> dict[str, list[float]]:
    """Columns of ``run_dir/metrics.csv`` (or of ``run_dir`` itself, a ``.csv`` file) as float lists
    (blank cells become NaN)."""
    path = Path(run_dir)
    path = path if path.suffix == ".csv" else path / "metrics.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise ValueError(f"{path} has no rows yet")
    return {key: [float(row[key]) if row[key] not in ("", None) else float("nan") for row in rows] for key in rows[0]}


def plot_training_curve(run_dir, out_path, smooth: int = 20) -> Path:
    """Write four panels: team return and training success over agent-steps, validation
    SR and AS over wall-clock minutes, and the curriculum's step limit.

    Return and success are averaged over a trailing window of ``smooth``
    updates (each update's value is the mean over the episodes it ended);
    validation points (``val_success_rate``, ``val_average_steps``) are
    plotted as they are, with the best policy's update marked.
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

    figure, axes = plt.subplots(1, 4, figsize=(18, 3.9))
    panels = [
        ("team return per episode", trailing_mean(metrics["episode_return"])),
        ("training success rate (all targets found)", trailing_mean(metrics["success_rate"])),
    ]
    for axis, (title, values) in zip(axes[:2], panels):
        axis.plot(steps, values)
        axis.set_title(title, fontsize=10)
        axis.set_xlabel("agent-steps (millions)")
        axis.grid(alpha=0.3)
    validation = axes[2]
    points = [(t / 60, sr, steps_) for t, sr, steps_ in zip(metrics["wall_time"], metrics.get("val_success_rate", []),
                                                             metrics.get("val_average_steps", [])) if sr == sr]
    if points:
        minutes = [p[0] for p in points]
        validation.plot(minutes, [100 * p[1] for p in points], marker="o", markersize=3, color="tab:green",
                        label="SR (%)")
        validation.plot(minutes, [p[2] for p in points], marker="s", markersize=3, color="tab:purple",
                        label="AS (steps)")
        best = max(range(len(points)), key=lambda i: (points[i][1], -points[i][2]))
        validation.axvline(minutes[best], color="grey", linestyle="--", linewidth=1,
                           label=f"best: {100 * points[best][1]:.1f}% / {points[best][2]:.1f}")
        validation.legend(fontsize=8)
    else:
        validation.text(0.5, 0.5, "no validation in this run", ha="center", va="center", transform=validation.transAxes)
    validation.set_title("validation (train-split scenarios, 250 steps)", fontsize=10)
    validation.set_xlabel("wall-clock minutes")
    validation.grid(alpha=0.3)
    axes[3].plot(steps, metrics["curriculum_limit"])
    axes[3].set_title("curriculum step limit", fontsize=10)
    axes[3].set_xlabel("agent-steps (millions)")
    axes[3].grid(alpha=0.3)
    minutes = metrics["wall_time"][-1] / 60
    figure.suptitle(f"{Path(run_dir).name}: {metrics['agent_steps'][-1] / 1e6:.2f} M agent-steps in {minutes:.0f} min")
    figure.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out_path, dpi=110)
    plt.close(figure)
    return out_path
