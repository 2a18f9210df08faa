"""``piloc bench grid`` and ``piloc bench sweep``: what Ray costs over the local way, on the same work.

* ``grid``: one evaluation grid (Frontier on several seeds) on the process
  pool, then on a local Ray instance, the same workers; seconds in all and
  per evaluation, and Ray's start-up on its own.
* ``sweep``: the same training trials one after another (``--backend
  serial``), then as Ray Tune trials one at a time (the same compute, so the
  difference is Ray's overhead), then two at a time.

Both need the machine to themselves; the docs' tables come from these.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def grid(args: argparse.Namespace) -> int:
    from piloc.studies import ray_cluster
    from piloc.studies.grid import EvalJob, run_grid

    jobs = [EvalJob(key=f"frontier-s{seed}", policy="frontier",
                    eval={"scenarios": args.scenarios, "max_steps": args.max_steps, "seed": seed})
            for seed in range(args.evaluations)]
    rows = []
    started = time.perf_counter()
    run_grid(jobs, "process", args.workers, log=None)
    rows.append(("process pool", time.perf_counter() - started, 0.0))
    started = time.perf_counter()
    ray_cluster.connect(num_cpus=args.workers)
    ray_start = time.perf_counter() - started
    run_grid(jobs, "ray", args.workers, log=None)
    rows.append(("local Ray", time.perf_counter() - started, ray_start))
    print(f"{args.evaluations} Frontier evaluations of {args.scenarios} scenarios x {args.max_steps} steps, "
          f"{args.workers} workers")
    print("| backend | seconds | seconds per evaluation | of which Ray start-up (s) | per evaluation after "
          "start-up | vs process pool |")
    print("|---|---|---|---|---|---|")
    for name, seconds, start_up in rows:
        print(f"| {name} | {seconds:.1f} | {seconds / args.evaluations:.2f} | {start_up:.1f} | "
              f"{(seconds - start_up) / args.evaluations:.2f} | {seconds / rows[0][1]:.2f}x |")
    return 0


def sweep(args: argparse.Namespace) -> int:
    from piloc.studies import sweep as sweeps

    overrides = [f"train.total_env_steps={args.env_steps}", "train.validate_every=0", "train.torch_threads=1",
                 "train.checkpoint_every=5", *args.overrides]
    trials = sweeps.grid_trials(["piloc"], [], list(range(1, args.trials + 1)), overrides)
    root = Path(tempfile.mkdtemp(prefix="piloc-bench-sweep-"))
    rows = []
    try:
        for label, backend, workers in (("one after another (serial)", "serial", 1),
                                        ("Ray Tune, one at a time", "ray", 1),
                                        ("Ray Tune, two at a time", "ray", 2)):
            started = time.perf_counter()
            sweeps.run_sweep(sweeps.Sweep(root / f"{backend}-{workers}", list(trials)), backend=backend,
                             workers=workers, log=None)
            rows.append((label, time.perf_counter() - started))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"{args.trials} trials of piloc train, {args.env_steps} environment steps each "
          f"({' '.join(overrides)})")
    print("| how | seconds | seconds per trial | vs serial |")
    print("|---|---|---|---|")
    for label, seconds in rows:
        print(f"| {label} | {seconds:.1f} | {seconds / args.trials:.1f} | {seconds / rows[0][1]:.3f}x |")
    overhead = rows[1][1] / rows[0][1] - 1
    print(f"Ray's overhead over running the same trials one after another: {100 * overhead:+.1f}%")
    return 0


def add_commands(groups) -> None:
    parser = groups.add_parser("grid", help="an evaluation grid on the process pool vs local Ray")
    parser.add_argument("--evaluations", type=int, default=8, help="evaluations in the grid (default: 8)")
    parser.add_argument("--scenarios", type=int, default=128, help="scenarios per evaluation (default: 128)")
    parser.add_argument("--max-steps", type=int, default=250, help="episode step limit (default: 250)")
    parser.add_argument("--workers", type=int, default=2, help="evaluations at once (default: 2)")
    parser.set_defaults(handler=grid)
    parser = groups.add_parser("sweep", help="training trials one after another vs as Ray Tune trials")
    parser.add_argument("overrides", nargs="*", help="more key=value overrides for every trial")
    parser.add_argument("--trials", type=int, default=3, help="trials (seeds 1..N; default: 3)")
    parser.add_argument("--env-steps", type=int, default=12288,
                        help="train.total_env_steps of each trial (default: 12288: 6 updates of 64 x 32)")
    parser.set_defaults(handler=sweep)
