"""``piloc bench ...``: the benchmark commands."""

from __future__ import annotations


def add_commands(subparsers) -> None:
    from piloc.bench import sim_bench

    bench = subparsers.add_parser("bench", help="benchmarks (their tables go in docs/performance.md)")
    groups = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    groups.required = True
    sim = groups.add_parser("sim", help="simulator step vs numpy reference vs the machine's floor")
    sim_bench.add_arguments(sim)
    sim.set_defaults(handler=sim_bench.run)
