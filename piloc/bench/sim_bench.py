"""Benchmark of the simulator step: Taichi kernels, numpy reference and the machine's floor.

``piloc bench sim`` measures, for each batch size, in a fresh process (so
that each size's resident memory is its own):

* the Taichi step with observation building, in agent-steps per second:
  the time of the simulator's kernel launches inside each ``env.step``
  (``Simulator.kernel_seconds``; one launch per step with range comm, plus
  the resets of finished episodes), which is the world step the numpy
  reference's ``step`` is compared with;
* the whole ``env.step`` beside it: the kernels plus the env's torch
  bookkeeping (action checks, rewards and comm costs where plugins compute
  them, episode sums, ends, auto-reset) and any plugin's own work;
* the numpy reference's step (on at most ``--reference-envs`` environments:
  it loops over environments in Python, so its time is linear in ``B``);
* the floor: one plain torch copy of the bytes a step's observation holds
  (``grid`` + ``pheromone`` + ``state``), the least any step could cost
  (the faster of a one-thread and an all-threads copy);
* the peak resident memory of the process while it steps (the floor's
  buffers are allocated after it is read).

Medians over ``--steps`` timed steps after ``--warmup`` steps, with uniform
random actions on the real training maps. The floor is timed in blocks
that alternate with the steps' (10 steps, then 10 copies with one thread
and 10 with all threads, from a snapshot into a spare set, and again), so that both
medians come from the same stretch of a machine whose speed drifts, while
steps still follow steps and copies copies, as they would alone. Between
runs the speed drifts by tens of percent, so each size runs ``--repeats``
times and its row is the run with the median step/floor ratio, with every
run's ratio beside it.

All environments start their episodes together, so the timed steps are
episode steps ``warmup`` to ``warmup + steps``: later steps cost more (more
cells seen, more pheromone to evaporate), which ``--warmup`` lets you time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

DEFAULT_SIZES = (1, 64, 1024, 16384)
#: Steps, then copies of each thread setting, per block of the timing (see above).
FLOOR_BLOCK = 10


def median_seconds(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def measure_one(batch: int, agents: int, steps: int, warmup: int, reference_envs: int, extra: str | None,
                backend: str = "cpu") -> dict:
    """Time one batch size in this process and return its row.

    On a GPU backend every timed step and copy ends with a device sync (the
    launches are asynchronous), and the Taichi step column is env.step.
    """
    import torch

    from piloc.maps import load_dungeon
    from piloc.sim.config import WorldConfig
    from piloc.sim.reference import ReferenceWorld

    torch.set_num_threads(os.cpu_count() or 1)
    maps = load_dungeon("train")
    config = WorldConfig(n_agents=agents, backend=backend)
    env = _build_env(config, maps, batch, extra)
    env.reset(seed=0)
    generator = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 4, (warmup + steps, batch, agents), generator=generator, dtype=torch.int32)
    actions = actions.to(env.device)
    on_gpu = backend != "cpu"

    def sync():
        if on_gpu:
            import taichi as ti

            ti.sync()
            if torch.cuda.is_available():
                torch.cuda.synchronize()
    for t in range(warmup):
        env.step(actions[t])
    step_times, kernel_times = [], []

    def timed_steps(block_start):
        for t in range(block_start, min(block_start + FLOOR_BLOCK, warmup + steps)):
            kernels_before = env.sim.kernel_seconds
            sync()
            start = time.perf_counter()
            env.step(actions[t])
            sync()
            step_times.append(time.perf_counter() - start)
            kernel_times.append(step_times[-1] if on_gpu else env.sim.kernel_seconds - kernels_before)

    timed_steps(warmup)
    # The simulator's peak memory, before the floor's buffers below exist.
    peak_rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    # The floor: the observation's bytes copied once, from a snapshot into a
    # spare set. (Copying from the live buffers, just written by the kernel's
    # threads, measured up to twice as slow here, which would flatter the ratio.)
    sources = [tensor.clone() for tensor in env.observation.values()]
    targets = [torch.empty_like(tensor) for tensor in sources]
    floor_bytes = sum(tensor.numel() * tensor.element_size() for tensor in sources)

    def copy_once():
        for target, source in zip(targets, sources):
            target.copy_(source)

    # Blocks of steps and of copies, alternating. The copy runs with one and
    # with all torch threads and the faster is the floor: on a shared 2-core
    # machine a two-thread copy can wait on a busy core, which would flatter
    # the ratio. (Interleaving single steps and copies would time both with
    # cold caches, each evicting the other's data.)
    all_threads = os.cpu_count() or 1
    copy_times = {threads: [] for threads in sorted({1, all_threads})}
    for block_start in range(warmup, warmup + steps, FLOOR_BLOCK):
        if block_start > warmup:  # the first block ran above
            timed_steps(block_start)
        for threads, times in copy_times.items():
            torch.set_num_threads(threads)
            for _ in range(FLOOR_BLOCK):
                sync()
                start = time.perf_counter()
                copy_once()
                sync()
                times.append(time.perf_counter() - start)
        torch.set_num_threads(all_threads)
    env_step_time = float(np.median(step_times))
    step_time = float(np.median(kernel_times))  # the Taichi step: the simulator's kernels in env.step
    floor_time = min(float(np.median(times)) for times in copy_times.values())

    reference_batch = min(batch, reference_envs)
    reference = ReferenceWorld(config, maps.grids[:200])
    reference.reset(list(range(reference_batch)))
    reference_actions = np.random.default_rng(0).integers(0, 4, (8, reference_batch, agents))
    counter = iter(range(8))
    reference_time = median_seconds(lambda: reference.step(reference_actions[next(counter)]), 5)
    reference_time_per_env = reference_time / reference_batch

    return {
        "batch": batch,
        "backend": backend,
        "agents": agents,
        "variant": extra or "bare",
        "step_ms": step_time * 1e3,
        "agent_steps_per_s": batch * agents / step_time,
        "env_step_ms": env_step_time * 1e3,
        "env_agent_steps_per_s": batch * agents / env_step_time,
        "env_step_over_floor": env_step_time / floor_time,
        "reference_envs": reference_batch,
        "reference_agent_steps_per_s": agents / reference_time_per_env,
        "floor_ms": floor_time * 1e3,
        "floor_mb": floor_bytes / 1e6,
        "step_over_floor": step_time / floor_time,
        "taichi_over_reference": reference_time_per_env * batch / step_time,
        "peak_rss_mb": peak_rss_kib / 1024,
    }


def _build_env(config, maps, batch, extra):
    from piloc.bench.variants import build_variant

    return build_variant(extra or "bare", config, maps, batch)


def format_table(rows: list[dict]) -> str:
    header = (
        "| B | variant | Taichi step (ms) | agent-steps/s | env.step (ms) | env.step agent-steps/s | "
        "reference agent-steps/s | floor (ms) | Taichi step / floor (runs) | env.step / floor | "
        "Taichi / reference | peak RSS (MB) |"
    )
    lines = [header, "|" + "---|" * 12]
    for row in rows:
        lines.append(
            f"| {row['batch']} | {_variant(row)} | {row['step_ms']:.2f} | {row['agent_steps_per_s']:,.0f} | "
            f"{row['env_step_ms']:.2f} | {row['env_agent_steps_per_s']:,.0f} | "
            f"{row['reference_agent_steps_per_s']:,.0f} (on {row['reference_envs']} envs) | "
            f"{row['floor_ms']:.3f} | {row['step_over_floor']:.1f}x ({_runs(row)}) | "
            f"{row['env_step_over_floor']:.1f}x | "
            f"{row['taichi_over_reference']:,.0f}x | {row['peak_rss_mb']:,.0f} |"
        )
    return "\n".join(lines)


def _variant(row: dict) -> str:
    backend = row.get("backend", "cpu")
    return row["variant"] if backend == "cpu" else f"{row['variant']} ({backend})"


def _runs(row: dict) -> str:
    return ", ".join(f"{ratio:.1f}" for ratio in row.get("step_over_floor_runs", [row["step_over_floor"]]))


def machine_line() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def run(args: argparse.Namespace) -> int:
    rows = []
    variants = [None] + list(args.variant or [])
    for batch in args.sizes:
        for variant in variants:
            runs = []
            for _ in range(args.repeats):
                command = [sys.executable, "-m", "piloc.bench.sim_bench", "--one", str(batch),
                           "--agents", str(args.agents), "--steps", str(args.steps), "--warmup", str(args.warmup),
                           "--reference-envs", str(args.reference_envs), "--backend", args.backend]
                if variant:
                    command += ["--extra", variant]
                result = subprocess.run(command, capture_output=True, text=True)
                if result.returncode != 0:
                    print(result.stderr, file=sys.stderr)
                    return result.returncode
                runs.append(json.loads(result.stdout.strip().splitlines()[-1]))
            row = combine_runs(runs)
            rows.append(row)
            print(f"B={batch} {row['variant']}: {row['agent_steps_per_s']:,.0f} agent-steps/s, "
                  f"Taichi step/floor {row['step_over_floor']:.2f}x, env.step/floor "
                  f"{row['env_step_over_floor']:.2f}x (runs: "
                  f"{', '.join(f'{r:.2f}' for r in row['step_over_floor_runs'])})", file=sys.stderr)
    print(f"Machine: {machine_line()}")
    print(format_table(rows))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"machine": machine_line(), "rows": rows}, handle, indent=2)
    return 0


def combine_runs(runs: list[dict]) -> dict:
    """One row from repeated runs (fresh processes): the run with the median step/floor ratio.

    The machine's speed drifts between runs, so each run's ratio pairs a step
    time and a floor measured a few seconds apart; the row keeps the middle
    run whole (its step, floor and ratio belong together) and lists every
    run's ratio beside it.
    """
    ordered = sorted(runs, key=lambda run: run["step_over_floor"])  # the Taichi step's ratio
    row = dict(ordered[len(ordered) // 2])  # the upper middle for an even count: no flattering
    row["step_over_floor_runs"] = [run["step_over_floor"] for run in runs]
    row["agent_steps_per_s_runs"] = [run["agent_steps_per_s"] for run in runs]
    row["peak_rss_mb"] = max(run["peak_rss_mb"] for run in runs)
    return row


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=int, nargs="+", default=list(DEFAULT_SIZES), help="batch sizes B")
    parser.add_argument("--agents", type=int, default=2, help="agents per environment U")
    parser.add_argument("--steps", type=int, default=60, help="timed steps per size")
    parser.add_argument("--repeats", type=int, default=3,
                        help="fresh processes per size; the row is the run with the median step/floor ratio")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps first")
    parser.add_argument("--reference-envs", type=int, default=16, help="most environments the reference runs")
    parser.add_argument("--variant", action="append", help="also time a plugin variant (see piloc.bench.variants)")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    parser.add_argument("--backend", default="cpu", choices=("cpu", "cuda", "vulkan"),
                        help="where the simulator runs (default: cpu; cuda needs an NVIDIA GPU)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--extra", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one is not None:
        row = measure_one(args.one, args.agents, args.steps, args.warmup, args.reference_envs, args.extra,
                          args.backend)
        print(json.dumps(row))
        return 0
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())
