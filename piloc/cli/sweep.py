"""``piloc sweep``: a grid of training runs, as Ray Tune trials or one after another.

    piloc sweep [EXPERIMENT ...] --out DIR [--grid KEY=V1,V2 ...] [--seeds S1,S2] [override ...]
    piloc sweep --preset table1|ablation|scalability --out DIR [override ...]
    piloc sweep --out DIR --resume

Each trial is ``piloc train EXPERIMENT --run-dir DIR/runs/NAME`` with its
overrides; finished trials ship their policy into DIR as NAME.pt, so
``piloc experiment comparison|ablation|scalability --checkpoint-dir DIR``
evaluates them. A trial that dies is restarted from its last checkpoint
(``--max-failures``); a sweep whose driver died continues with ``--resume``.
Presets are the training runs behind the paper's tables, named as the
experiments expect. See docs/how-to/sweeps.md.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def _run(args: argparse.Namespace) -> int:
    from piloc.studies import sweep as sweeps

    experiments = [word for word in args.overrides if "=" not in word]
    overrides = [word for word in args.overrides if "=" in word]
    out_dir = Path(args.out)
    if args.resume:
        if experiments or overrides or args.grid or args.seeds or args.preset or args.name:
            raise ValueError("--resume continues the trials in DIR/sweep.yaml; give only --out and the run options "
                             "(--backend, --workers, --address ...)")
        sweep = sweeps.Sweep.load(out_dir)
    else:
        if args.preset:
            if experiments or args.grid or args.seeds or args.name:
                raise ValueError("--preset fixes the experiments, names and seeds; add only key=value overrides")
            trials = sweeps.preset_trials(args.preset, overrides)
        else:
            trials = sweeps.grid_trials(experiments or ["piloc"], args.grid or [], args.seeds, overrides, args.name)
        sweeps.check_trials(trials)
        sweep = sweeps.Sweep(out_dir, trials)
    if args.dry_run:
        for trial in sweep.trials:
            print(f"{trial.name}: piloc {' '.join(trial.command(out_dir, resume=False))}")
        return 0
    workers = args.workers or max(1, (os.cpu_count() or 1) // args.cpus_per_trial)
    print(f"sweep of {sweeps.plural(len(sweep.trials), 'trial')} in {out_dir} ({args.backend} backend"
          + (f", {workers} at once, {args.cpus_per_trial} CPU each" if args.backend == "ray" else "") + ")")
    rows = sweeps.run_sweep(sweep, backend=args.backend, workers=workers, cpus_per_trial=args.cpus_per_trial,
                            max_failures=args.max_failures, resume=args.resume, address=args.address)
    print((out_dir / "summary.md").read_text())
    return 0 if all(row["status"] == "finished" for row in rows) else 1


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(word) for word in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers, e.g. 1,2,3") from None
    if any(seed < 0 for seed in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: seeds must be distinct integers >= 0")
    return seeds


def add_commands(subparsers) -> None:
    from piloc.studies.sweep import BACKENDS, PRESETS

    parser = subparsers.add_parser("sweep", help="a grid of training runs (Ray Tune trials, or one after another)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("overrides", nargs="*", metavar="EXPERIMENT|override",
                        help="experiment names (default: piloc), then key=value overrides for every trial")
    parser.add_argument("--out", required=True, metavar="DIR", help="the sweep folder")
    parser.add_argument("--grid", action="append", metavar="KEY=V1,V2",
                        help="a config key (or group, e.g. comm) and its values; repeat for a product")
    parser.add_argument("--seeds", type=_seed_list, metavar="S1,S2", help="training seeds (train.seed) per grid point")
    parser.add_argument("--name", metavar="TEMPLATE",
                        help="trial names, e.g. '{experiment}-{n_agents}agents-s{seed}' (fields: experiment, seed, "
                             "each grid key's last part)")
    parser.add_argument("--preset", choices=sorted(PRESETS), help="the training runs behind a paper table")
    parser.add_argument("--backend", choices=BACKENDS, default="ray",
                        help="ray: Ray Tune trials (default; pip install \"piloc[ray]\"); serial: one after another")
    parser.add_argument("--workers", type=int, help="trials at once on Ray (default: CPUs / --cpus-per-trial)")
    parser.add_argument("--cpus-per-trial", type=int, default=1, help="CPUs Ray reserves per trial (default: 1)")
    parser.add_argument("--max-failures", type=int, default=2,
                        help="restarts of a trial that died, each from its last checkpoint (default: 2)")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="the Ray cluster (default: RAY_ADDRESS, else a local instance)")
    parser.add_argument("--resume", action="store_true", help="continue the sweep in --out")
    parser.add_argument("--dry-run", action="store_true", help="list the trials and their commands; run nothing")
    parser.set_defaults(handler=_run)
