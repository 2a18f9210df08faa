"""Results folders of the experiment commands: grouping runs, markdown tables, PNG plots.

Every experiment writes into its ``--out`` folder:

* ``results.md``: what was run (settings, seeds, command) and the tables,
  ours beside the paper's numbers, with the plots embedded;
* ``results.json``: per configuration, the metrics pooled over seeds, each
  seed's metrics, and the paper's numbers;
* PNG plots; ``runs/<key>/`` with every evaluation's ``results.json`` and
  ``episodes.csv``.

Numbers over several seeds pool all their episodes (so a 3-seed row is
750 episodes and its intervals are those of the pooled episodes);
``results.json`` also has the seed-to-seed standard deviation.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piloc.eval.metrics import Estimate, format_estimate
from piloc.eval.runner import EvalResult, pool_results

NOT_TRAINED = "not trained"
MISSING = "—"


@dataclass
class Summary:
    """The runs of one configuration (all seeds): labels, pooled result and each seed's."""

    labels: dict
    runs: list[EvalResult]
    pooled: EvalResult = field(init=False)

    def __post_init__(self):
        self.pooled = pool_results(self.runs, self.labels)

    def metric(self, name: str) -> Estimate:
        return self.pooled.metrics[name]

    def seed_std(self, name: str) -> float:
        values = [run.metrics[name].value for run in self.runs]
        return float(np.std(values, ddof=1)) if len(values) > 1 else math.nan

    def to_dict(self) -> dict:
        return {
            "labels": self.labels,
            "seeds": [run.eval["seed"] for run in self.runs],
            "episodes": len(self.pooled.episodes["success"]),
            "metrics": {name: e.to_dict() for name, e in self.pooled.metrics.items()},
            "seed_std": {name: _json_number(self.seed_std(name)) for name in self.pooled.metrics},
            "fallback_share": self.pooled.fallback_share,
            "per_seed": [{"seed": run.eval["seed"], "metrics": {n: e.to_dict() for n, e in run.metrics.items()},
                          "fallback_share": run.fallback_share, "wall_time_s": run.wall_time_s}
                         for run in self.runs],
        }


def summarize(results: Sequence[EvalResult], by: Sequence[str]) -> list[Summary]:
    """Group results whose ``labels`` agree on ``by`` (first-seen order) and pool each group."""
    groups: dict[tuple, list[EvalResult]] = {}
    for result in results:
        groups.setdefault(tuple(result.labels.get(key) for key in by), []).append(result)
    return [Summary({key: value for key, value in zip(by, group)}, runs) for group, runs in groups.items()]


def _json_number(value):
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else value


# --------------------------------------------------------------------- text
def cell(summary: Summary | None, name: str) -> str:
    """A table cell: the pooled estimate with its interval, or "not trained"."""
    return NOT_TRAINED if summary is None else format_estimate(name, summary.metric(name))


def paper_cell(name: str, value: float | None) -> str:
    if value is None:
        return MISSING
    return f"{100 * value:.1f}%" if name == "SR" else f"{value:g}"


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


@dataclass
class Settings:
    """What an experiment ran with, for the header of ``results.md``."""

    experiment: str
    scenarios: int
    seeds: list[int]
    max_steps: int
    backend: str
    workers: int
    quick: bool
    overrides: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0

    def markdown(self) -> str:
        command = "piloc " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "(python API)"
        override_text = " ".join(self.overrides) or "none"
        return "\n".join([
            f"- command: `{command}`",
            f"- date: {time.strftime('%Y-%m-%d %H:%M:%S')}; wall time {self.wall_time_s:.0f} s "
            f"({self.backend} backend, {self.workers} workers)",
            f"- protocol: {self.scenarios} scenarios per seed from the test split, seeds {self.seeds} "
            f"(each seed is a separate scenario draw), at most {self.max_steps} steps"
            + (" (--quick)" if self.quick else ""),
            f"- base experiment config: `{self.experiment}`; overrides: {override_text}",
            "- cells: value [95% interval] over the pooled episodes of all seeds; SR Wilson, AS/ANTO/messages "
            "normal, SV percentile bootstrap (piloc.eval.metrics); per-seed numbers in results.json",
        ])


def write_results(out_dir: Path, title: str, settings: Settings, sections: Sequence[str], data: dict) -> Path:
    """Write ``results.md`` (title, settings, sections) and ``results.json`` (``data``); returns the .md path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    text = "\n\n".join([f"# {title}", settings.markdown(), *sections]) + "\n"
    path = out_dir / "results.md"
    path.write_text(text)
    payload = {"title": title, "settings": settings.__dict__, **data}
    (out_dir / "results.json").write_text(json.dumps(payload, indent=1, default=_json_number, allow_nan=False) + "\n")
    return path


# -------------------------------------------------------------------- plots
@dataclass
class Series:
    """One set of bars or one line: values (None = absent) and optional intervals."""

    label: str
    values: list[float | None]
    intervals: list[tuple[float, float] | None] | None = None
    note: str = ""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _absent(value) -> bool:
    return value is None or math.isnan(value)


def _percent(name: str) -> bool:
    return name == "SR"


def bar_chart(path: Path, groups: Sequence[str], panels: dict[str, list[Series]], title: str = "") -> Path:
    """Grouped bars, one panel per metric; an absent value leaves an empty slot marked with its note."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.2), squeeze=False)
    x = np.arange(len(groups))
    for axis, (metric, series_list) in zip(axes[0], panels.items()):
        width = 0.8 / max(len(series_list), 1)
        scale = 100.0 if _percent(metric) else 1.0
        for s, series in enumerate(series_list):
            offset = (s - (len(series_list) - 1) / 2) * width
            for g, value in enumerate(series.values):
                if _absent(value) and series.note:
                    axis.text(x[g] + offset, 1, series.note, rotation=90, ha="center", va="bottom", fontsize=7)
            heights = [0.0 if _absent(v) else scale * v for v in series.values]
            errors = None
            if series.intervals is not None:
                lower, upper = [], []
                for value, interval in zip(series.values, series.intervals):
                    if _absent(value) or interval is None or any(_absent(b) for b in interval):
                        lower.append(0.0)
                        upper.append(0.0)
                    else:
                        lower.append(max(0.0, scale * (value - interval[0])))
                        upper.append(max(0.0, scale * (interval[1] - value)))
                errors = [lower, upper]
            axis.bar(x + offset, heights, width, label=series.label, yerr=errors, capsize=3)
        axis.set_xticks(x, groups, rotation=20, ha="right", fontsize=8)
        axis.set_ylabel(f"{metric} (%)" if _percent(metric) else metric)
        if _percent(metric):
            axis.set_ylim(0, 105)
        axis.grid(axis="y", alpha=0.3)
        axis.legend(fontsize=7)
    return _save_figure(plt, figure, path, title)


def line_chart(path: Path, x: Sequence[float], panels: dict[str, list[Series]], xlabel: str,
               title: str = "", reverse_x: bool = False) -> Path:
    """Lines over ``x``, one panel per metric; absent values are skipped; paper points as markers only."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.0), squeeze=False)
    for axis, (metric, series_list) in zip(axes[0], panels.items()):
        scale = 100.0 if _percent(metric) else 1.0
        for series in series_list:
            points = [(xv, v, iv) for xv, v, iv in zip(x, series.values, series.intervals or [None] * len(x))
                      if not _absent(v)]
            if not points:
                continue
            xs = [p[0] for p in points]
            ys = [scale * p[1] for p in points]
            style = {"linestyle": "none", "marker": "*", "markersize": 11} if series.note == "paper" else {"marker": "o"}
            axis.plot(xs, ys, label=series.label, **style)
            bands = [(xv, scale * iv[0], scale * iv[1]) for xv, _, iv in points
                     if iv is not None and not any(_absent(b) for b in iv)]
            if bands and len(bands) == len(points):
                axis.fill_between([b[0] for b in bands], [b[1] for b in bands], [b[2] for b in bands], alpha=0.15)
        axis.set_xticks(list(x))
        axis.set_xlabel(xlabel)
        axis.set_ylabel(f"{metric} (%)" if _percent(metric) else metric)
        if _percent(metric):
            axis.set_ylim(0, 105)
        if reverse_x:
            axis.invert_xaxis()
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    return _save_figure(plt, figure, path, title)


def series_of(label: str, summaries: Sequence[Summary | None], metric: str, note: str = "") -> Series:
    """Our values of ``metric`` for each slot (None where a configuration has no run)."""
    values = [None if s is None else s.metric(metric).value for s in summaries]
    intervals = [None if s is None else (s.metric(metric).low, s.metric(metric).high) for s in summaries]
    return Series(label, values, intervals, note)


def _save_figure(plt, figure, path: Path, title: str) -> Path:
    """Title, lay out, write and close a figure; return its path."""
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
