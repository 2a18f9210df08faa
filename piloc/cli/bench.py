"""``piloc bench ...``: the benchmark commands."""

from __future__ import annotations


def add_commands(subparsers) -> None:
    from piloc.bench import clients_bench, ray_bench, sim_bench

    bench = subparsers.add_parser("bench", help="benchmarks (their tables go in docs/explanation/performance.md)")
    groups = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    groups.required = True
    sim = groups.add_parser("sim", help="simulator step vs numpy reference vs the machine's floor")
    sim_bench.add_arguments(sim)
    sim.set_defaults(handler=sim_bench.run)
    clients = groups.add_parser("clients", help="the batched env vs the TorchRL env over it, on the same actions")
    clients_bench.add_arguments(clients)
    clients.set_defaults(handler=clients_bench.run)
    train = groups.add_parser("train", help="MAPPO training: speed, time shares, FLOP rate vs a dense matmul",
                              add_help=False)
    train.add_argument("overrides", nargs="*", help="passed to python -m piloc.train.bench (try --help)")
    train.set_defaults(handler=_train_bench, passthrough=("bench", "train"))
    ray_bench.add_commands(groups)
    quality = groups.add_parser("quality", help="time to quality: minutes and agent-steps until a run's validation "
                                                "SR reached 90%%, 95%% and Frontier's level")
    quality.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders (metrics.csv, config.yaml)")
    quality.set_defaults(handler=_quality)


def _train_bench(args) -> int:
    from piloc.train import bench

    return bench.main(args.overrides)


def _quality(args) -> int:
    from piloc.train.quality import quality_table

    print(quality_table(args.run_dirs))
    return 0
