"""Training sweeps: a grid of ``piloc train`` runs, one after another or as Ray Tune trials.

A sweep is a list of :class:`Trial` (a name, an experiment, overrides); the
grid (``--grid KEY=V1,V2``, several experiments, several seeds) or a preset
of the paper's tables (:data:`PRESETS`) makes it. Every trial is the same
``piloc train`` command a user would type, run in a child process with
``--resume`` whenever its run folder holds a checkpoint, so:

* a trial that dies (its process killed, its node lost) continues from its
  last piloc checkpoint when it is restarted, by Ray Tune's
  ``FailureConfig(max_failures)`` or by ``--resume``;
* a sweep whose driver was killed continues with ``piloc sweep --out DIR
  --resume``: finished trials are kept, the others resume; since piloc's
  resume is bit-identical, the results are those of an uninterrupted sweep
  (when the trials' budgets are step counts, not wall-clock limits).

The sweep folder::

    DIR/sweep.yaml          the trials, written once; --resume reads it
    DIR/runs/NAME/          each trial's run folder (the usual piloc train layout)
    DIR/NAME.pt             each finished trial's policy, with NAME.yaml,
                            NAME-metrics.csv and NAME-training-curve.png (the
                            piloc/policies layout), so ``--checkpoint-dir DIR``
                            feeds piloc experiment comparison|ablation|scalability
    DIR/summary.md, .csv    one row per trial
    DIR/ray/                Ray Tune's experiment state (backend ray)

On a cluster, ``DIR`` must be on storage every node reads and writes (NFS or
the like): a restarted trial finds its checkpoint there.
"""

from __future__ import annotations

import csv
import ctypes
import itertools
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from piloc.studies import ray_cluster

BACKENDS = ("serial", "ray")
SWEEP_FILE = "sweep.yaml"
#: Added to every trial: a sweep's children write logs, not progress bars.
TRIAL_DEFAULTS = ("train.progress=false",)
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")

# The budgets piloc/policies/README.md gives for the shipped files.
#: Every row of table 1 (PILOC's seeds, the paper model, IPPO, MASAC, QMIX): an hour each, three runs side by
#: side, one thread each.
_HEADLINE = ("train.time_limit_minutes=60", "train.total_env_steps=100000000", "train.torch_threads=1")
#: The ablation's six files and the 3 to 5 agent files: 20 minutes each, three side by side.
_ABLATION = ("train.time_limit_minutes=20", "train.total_env_steps=100000000", "train.torch_threads=1")
#: Presets: the training runs behind each of the paper's tables, named as
#: :mod:`piloc.studies.shipped` expects, with the budgets the shipped files had.
PRESETS: dict[str, list[tuple[str, str, tuple[str, ...]]]] = {
    "table1": [
        ("piloc", "piloc", ("train.seed=1", *_HEADLINE)),
        ("piloc-seed2", "piloc", ("train.seed=2", *_HEADLINE)),
        ("piloc-seed3", "piloc", ("train.seed=3", *_HEADLINE)),
        ("piloc-paper", "piloc", ("model=paper", "train.seed=1", *_HEADLINE)),
        ("ippo", "ippo", ("train.seed=1", *_HEADLINE)),
        ("masac", "piloc", ("algo=masac", "train.seed=1", *_HEADLINE)),
        ("qmix", "piloc", ("algo=qmix", "train.seed=1", *_HEADLINE)),
    ],
    "ablation": [
        ("piloc-com-ph", "piloc-com-ph", ("train.seed=1", *_ABLATION)),
        ("piloc-ph", "piloc-ph", ("train.seed=1", *_ABLATION)),
        ("piloc-com", "piloc-com", ("train.seed=1", *_ABLATION)),
        ("piloc-ablation", "piloc", ("train.seed=1", *_ABLATION)),
        ("piloc-ablation-seed2", "piloc", ("train.seed=2", *_ABLATION)),
        ("piloc-ablation-seed3", "piloc", ("train.seed=3", *_ABLATION)),
    ],
    "scalability": [
        (f"piloc-{n}agents", "piloc", (f"world.n_agents={n}", "train.seed=1", *_ABLATION))
        for n in (3, 4, 5)
    ],
}


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: ``piloc train EXPERIMENT --run-dir DIR/runs/NAME OVERRIDES``."""

    name: str
    experiment: str
    overrides: tuple[str, ...] = ()

    def command(self, sweep_dir: Path, resume: bool) -> list[str]:
        """The ``piloc train`` arguments of this trial."""
        run_dir = run_folder(sweep_dir, self.name)
        return ["train", self.experiment, "--run-dir", str(run_dir), *(["--resume"] if resume else []),
                *TRIAL_DEFAULTS, *self.overrides]


@dataclass
class Sweep:
    """A sweep folder and its trials (module doc)."""

    out_dir: Path
    trials: list[Trial] = field(default_factory=list)

    def save(self) -> Path:
        path = self.out_dir / SWEEP_FILE
        self.out_dir.mkdir(parents=True, exist_ok=True)
        records = [{"name": t.name, "experiment": t.experiment, "overrides": list(t.overrides)} for t in self.trials]
        OmegaConf.save(OmegaConf.create({"trials": records}), path)
        return path

    @classmethod
    def load(cls, out_dir) -> Sweep:
        path = Path(out_dir) / SWEEP_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: --resume needs a sweep folder a piloc sweep started")
        records = OmegaConf.to_container(OmegaConf.load(path))["trials"]
        return cls(Path(out_dir), [Trial(r["name"], r["experiment"], tuple(r["overrides"])) for r in records])


def plural(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"


def run_folder(sweep_dir: Path, name: str) -> Path:
    return Path(sweep_dir) / "runs" / name


def trial_finished(sweep_dir: Path, name: str) -> bool:
    """A trial is finished once its policy is shipped into the sweep folder (its last step)."""
    return (Path(sweep_dir) / f"{name}.pt").is_file()


# ---------------------------------------------------------------- making the trial list

def grid_trials(experiments: list[str], grid: list[str], seeds: list[int] | None, overrides: list[str],
                name_template: str | None = None) -> list[Trial]:
    """The cartesian product of experiments x grid values x seeds, each with ``overrides`` appended.

    Args:
        experiments: experiment names or YAML paths.
        grid: ``KEY=V1,V2,...`` entries (a config key or a group such as ``comm``).
        seeds: training seeds (``train.seed``); None keeps the config's.
        overrides: ``key=value`` for every trial.
        name_template: ``str.format`` template over ``experiment``, ``seed`` and
            each grid key's last dotted part (``world.n_agents`` -> ``n_agents``);
            default: the experiment, then ``-KEYVALUE`` per grid key, then ``-seedS``.
    Raises:
        ValueError for a malformed grid entry, an unknown template field, or two trials with one name.
    """
    axes = []
    for entry in grid:
        key, sep, values = entry.partition("=")
        choices = [value for value in values.split(",") if value]
        if not sep or not key or not choices:
            raise ValueError(f"--grid {entry!r} must look like KEY=VALUE1,VALUE2 (e.g. world.n_agents=2,3)")
        axes.append((key, choices))
    if len({key for key, _ in axes}) != len(axes):
        raise ValueError(f"--grid names a key twice: {[key for key, _ in axes]}")
    trials = []
    seed_axis = seeds if seeds else [None]
    for experiment in experiments:
        for values in itertools.product(*[choices for _, choices in axes]):
            for seed in seed_axis:
                named_values = {key.rsplit(".", 1)[-1]: value for (key, _), value in zip(axes, values)}
                name = _trial_name(name_template, Path(experiment).stem, named_values, seed)
                trial_overrides = [f"{key}={value}" for (key, _), value in zip(axes, values)]
                if seed is not None:
                    trial_overrides.append(f"train.seed={seed}")
                trials.append(Trial(name, experiment, tuple(trial_overrides + list(overrides))))
    check_names(trials)
    return trials


def preset_trials(preset: str, overrides: list[str]) -> list[Trial]:
    """The trials of a preset (:data:`PRESETS`), each with ``overrides`` appended (they win)."""
    if preset not in PRESETS:
        raise ValueError(f"--preset {preset!r} is not known; allowed: {', '.join(PRESETS)}")
    return [Trial(name, experiment, (*preset_overrides, *overrides))
            for name, experiment, preset_overrides in PRESETS[preset]]


def _trial_name(template: str | None, experiment: str, named_values: dict[str, str], seed: int | None) -> str:
    if template is None:
        parts = [experiment, *(f"{name}{value}" for name, value in named_values.items())]
        return "-".join(parts + ([f"seed{seed}"] if seed is not None else []))
    fields = {"experiment": experiment, "seed": seed, **named_values}
    try:
        return template.format(**fields)
    except (KeyError, IndexError) as error:
        raise ValueError(f"--name {template!r} uses {error}, which is not one of: {', '.join(fields)}") from error


def check_names(trials: list[Trial]) -> None:
    names = [trial.name for trial in trials]
    for name in names:
        if not NAME_PATTERN.match(name):
            raise ValueError(f"trial name {name!r} must be a plain file stem (letters, digits, . _ + -)")
    duplicate = next((name for name in names if names.count(name) > 1), None)
    if duplicate:
        raise ValueError(f"two trials are named {duplicate!r}; give --name a template that tells them apart")


def check_trials(trials: list[Trial]) -> None:
    """Load every trial's config here, so that a bad override fails before anything runs."""
    from piloc.config import load_config, train_config, world_config

    for trial in trials:
        try:
            config = load_config(trial.experiment, [*TRIAL_DEFAULTS, *trial.overrides])
            train_config(config)
            world_config(config)
        except (ValueError, FileNotFoundError) as error:
            raise ValueError(f"trial {trial.name}: {error}") from error


# ---------------------------------------------------------------- running one trial

def run_trial(trial: Trial, sweep_dir, report: Callable[[dict], None] | None = None,
              poll_seconds: float = 1.0) -> dict:
    """Run (or resume, or skip when finished) one trial and ship its policy; return its last metrics row.

    The trainer runs in a child process that dies with its parent (Linux
    ``PR_SET_PDEATHSIG``), so a killed worker never leaves an orphan writing
    to the run folder. ``report(row)`` is called with each new metrics row.
    Raises RuntimeError with the end of the trainer's error output when it fails.
    """
    sweep_dir = Path(sweep_dir)
    run_dir = run_folder(sweep_dir, trial.name)
    if trial_finished(sweep_dir, trial.name):
        row = last_row(run_dir)
        if report is not None and row:
            report(row)
        return row
    from piloc.train.mappo import CHECKPOINT_NAME

    run_dir.parent.mkdir(parents=True, exist_ok=True)
    log_path = run_dir.parent / f"{trial.name}.log"
    resume = (run_dir / CHECKPOINT_NAME).is_file()
    arguments = trial.command(sweep_dir, resume)
    with log_path.open("a") as log:
        log.write(f"$ piloc {' '.join(arguments)}\n")
        log.flush()
        launcher = f"from piloc.studies.sweep import exec_trainer; exec_trainer({os.getpid()})"
        child = subprocess.Popen([sys.executable, "-c", launcher, *arguments], stdout=log, stderr=subprocess.STDOUT,
                                 env={**os.environ, "TI_SKIP_VERSION_CHECK": "ON"})
        seen, code = 0, None
        while code is None:
            try:
                code = child.wait(timeout=poll_seconds)  # returns as soon as the trainer ends
            except subprocess.TimeoutExpired:
                pass
            if report is not None:
                rows = read_rows(run_dir)
                for row in rows[seen:]:
                    report(row)
                seen = len(rows)
    if code != 0:
        tail = log_path.read_text().strip().splitlines()[-5:]
        raise RuntimeError(f"trial {trial.name} failed (exit code {code}); the end of {log_path}:\n  "
                           + "\n  ".join(tail))
    from piloc.train.ship import ship_policy

    ship_policy(run_dir, trial.name, sweep_dir, best=(run_dir / "policy-best.pt").is_file())
    return last_row(run_dir)


def exec_trainer(parent_pid: int) -> None:
    """The trial's child process: ask to die with the parent, then become ``piloc ARGUMENTS``.

    ``PR_SET_PDEATHSIG`` (Linux) makes the kernel SIGKILL this process when
    the thread that started it ends, and survives the ``exec``; checking the
    parent's pid afterwards closes the gap where it died first.
    """
    if sys.platform.startswith("linux"):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
        if os.getppid() != parent_pid:
            os._exit(1)
    os.execv(sys.executable, [sys.executable, "-m", "piloc.cli", *sys.argv[1:]])


def read_rows(run_dir: Path) -> list[dict]:
    """The run's metrics.csv rows (numbers as floats), or [] before the first update."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    complete = [row for row in rows if None not in row.values()]  # a row being written has missing fields
    return [{key: _number(value) for key, value in row.items()} for row in complete]


def last_row(run_dir: Path) -> dict:
    rows = read_rows(run_dir)
    return rows[-1] if rows else {}


def _number(value: str):
    try:
        return float(value)
    except (TypeError, ValueError):
        return value


# ---------------------------------------------------------------- running a sweep

def run_sweep(sweep: Sweep, backend: str = "serial", workers: int = 1, cpus_per_trial: int = 1,
              max_failures: int = 2, resume: bool = False, address: str | None = None,
              log: Callable[[str], None] | None = print) -> list[dict]:
    """Run every trial of ``sweep`` and write the summary; return its rows (one per trial, in order).

    Args:
        backend: "serial" (one child process after another, here) or "ray" (Ray Tune trials).
        workers: trials at once (backend ray).
        cpus_per_trial: CPUs Ray reserves for each trial.
        max_failures: times Ray Tune restarts a trial that died (it resumes from its checkpoint).
        resume: continue a sweep folder (its sweep.yaml, and Ray Tune's state when there is one).
        address: the Ray cluster (default: ``RAY_ADDRESS``, else a local instance).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} is not known; allowed: {', '.join(BACKENDS)}")
    for key, value in (("workers", workers), ("cpus_per_trial", cpus_per_trial)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{key}={value!r} must be an integer >= 1")
    if isinstance(max_failures, bool) or not isinstance(max_failures, int) or max_failures < 0:
        raise ValueError(f"max_failures={max_failures!r} must be an integer >= 0")
    if backend == "ray":
        _import_tune()  # before anything is written, so that the same command works once Ray is installed
    sweep.out_dir = Path(sweep.out_dir).resolve()
    if not resume:
        existing = sweep.out_dir / SWEEP_FILE
        if existing.is_file():
            raise FileExistsError(f"{existing} exists: continue that sweep with --resume, or choose another --out")
        sweep.save()
    started = time.perf_counter()
    if backend == "serial":
        for index, trial in enumerate(sweep.trials, 1):
            if log is not None:
                state = "finished, kept" if trial_finished(sweep.out_dir, trial.name) else "running"
                log(f"  [{index}/{len(sweep.trials)}] {trial.name}: {state}")
            run_trial(trial, sweep.out_dir)
    else:
        _run_tune(sweep, workers, cpus_per_trial, max_failures, resume, address)
    rows = summary_rows(sweep)
    write_summary(sweep, rows)
    if log is not None:
        log(f"{plural(len(rows), 'trial')} in {time.perf_counter() - started:.0f} s; "
            f"summary: {sweep.out_dir / 'summary.md'}")
    return rows


TUNE_NAME = "sweep"


def _import_tune():
    return ray_cluster.import_ray("piloc sweep --backend ray",
                                  "--backend serial (the trials one after another)")


def _tune_trial(config: dict, sweep_dir: str = "", trials: dict | None = None) -> None:
    from ray import tune

    report = getattr(tune, "report", None)
    if report is None:  # Ray < 2.7 keeps it in ray.train
        from ray.train import report
    trial = Trial(**trials[config["name"]])
    row = run_trial(trial, sweep_dir, report=lambda row: report(_tune_metrics(row)))
    report(_tune_metrics(row, done=True))


def _tune_metrics(row: dict, done: bool = False) -> dict:
    metrics = {key: value for key, value in row.items() if isinstance(value, float)}
    metrics["trial_finished"] = done
    return metrics


def _run_tune(sweep: Sweep, workers, cpus_per_trial, max_failures, resume, address) -> None:
    # Tune's own console tables repeat what piloc prints; its state and logs stay in DIR/ray.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    _, tune = _import_tune()
    ray_cluster.connect(address)
    trials = {t.name: {"name": t.name, "experiment": t.experiment, "overrides": t.overrides} for t in sweep.trials}
    trainable = tune.with_resources(
        tune.with_parameters(_tune_trial, sweep_dir=str(sweep.out_dir), trials=trials), {"cpu": cpus_per_trial})
    storage = sweep.out_dir / "ray"
    state = storage / TUNE_NAME
    if resume and tune.Tuner.can_restore(str(state)):
        tuner = tune.Tuner.restore(str(state), trainable=trainable, resume_unfinished=True, resume_errored=True)
    else:
        failure = getattr(tune, "FailureConfig", None)
        if failure is None:
            from ray.train import FailureConfig as failure
        tuner = tune.Tuner(
            trainable,
            param_space={"name": tune.grid_search([t.name for t in sweep.trials])},
            # One Ray worker process serves trial after trial (the trainer is a child of it anyway).
            tune_config=tune.TuneConfig(max_concurrent_trials=workers, reuse_actors=True),
            run_config=ray_cluster.run_config(tune, TUNE_NAME, storage,
                                              failure_config=failure(max_failures=max_failures)),
        )
    grid = tuner.fit()
    failed = [f"{result.config['name']}: {str(result.error).strip().splitlines()[-1]}"
              for result in grid if result.error is not None]
    if failed:
        raise RuntimeError("these trials failed (their run folders keep every checkpoint; fix the cause and "
                           "continue with --resume):\n  " + "\n  ".join(failed))


# ---------------------------------------------------------------- the summary

SUMMARY_FIELDS = ("name", "experiment", "overrides", "status", "update", "agent_steps", "minutes",
                  "best_val_success_rate", "best_val_average_steps", "policy")


def summary_rows(sweep: Sweep) -> list[dict]:
    """One row per trial, from its run folder (so every backend writes the same summary)."""
    rows = []
    for trial in sweep.trials:
        last = last_row(run_folder(sweep.out_dir, trial.name))
        finished = trial_finished(sweep.out_dir, trial.name)
        rows.append({
            "name": trial.name, "experiment": trial.experiment, "overrides": " ".join(trial.overrides),
            "status": "finished" if finished else ("started" if last else "not started"),
            "update": int(last["update"]) if last else "",
            "agent_steps": int(last["agent_steps"]) if last else "",
            "minutes": round(last["wall_time"] / 60, 2) if last else "",
            "best_val_success_rate": _maybe(last.get("best_val_success_rate")),
            "best_val_average_steps": _maybe(last.get("best_val_average_steps")),
            "policy": f"{trial.name}.pt" if finished else "",
        })
    return rows


def _maybe(value):
    return value if isinstance(value, float) and value == value else ""


def write_summary(sweep: Sweep, rows: list[dict]) -> tuple[Path, Path]:
    csv_path, md_path = sweep.out_dir / "summary.csv", sweep.out_dir / "summary.md"
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, SUMMARY_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    lines = [f"# Sweep {sweep.out_dir.name}", "",
             f"Policies are in this folder: `piloc experiment comparison|ablation|scalability "
             f"--checkpoint-dir {sweep.out_dir}` reads them by name.", "",
             "| trial | experiment | overrides | status | updates | agent-steps | minutes | best val. SR | "
             "best val. AS |", "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        sr = f"{100 * row['best_val_success_rate']:.1f}%" if row["best_val_success_rate"] != "" else "-"
        steps = f"{row['best_val_average_steps']:.1f}" if row["best_val_average_steps"] != "" else "-"
        lines.append(f"| {row['name']} | {row['experiment']} | `{row['overrides']}` | {row['status']} | "
                     f"{row['update']} | {row['agent_steps']} | {row['minutes']} | {sr} | {steps} |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path
