"""Benchmark of MAPPO training: where the time goes and how close the update runs to the machine's peak.

``python -m piloc.train.bench`` (or :func:`run_benchmark`) trains the default
network on the dungeon train split for a few updates and reports, from one run:

* end-to-end training speed in agent-steps per second (rollout and update
  together; the first ``warmup`` updates are not timed);
* the share of that time spent in the simulator (``env.step``), in the
  rollout's forward passes and in the update;
* the network's FLOPs per agent-sample, counted by
  ``torch.utils.flop_counter.FlopCounterMode`` (forward, and forward plus
  backward as the update runs it);
* the FLOP rate the update achieves, beside a dense matmul's rate measured
  in the same process with the same threads, in the arithmetic the update
  ran in (``train.precision``; the other of float32 and bfloat16 is
  reported too, from a smaller product);
* what validation adds: one validation's seconds, and its share of training
  time at ``train.validate_every`` (the timed updates run without it).

``--algos mappo,qmix,masac`` adds a table of the three trainers on the same
environment and model: end-to-end agent-steps per second, the update's
share, agent-samples trained per second (off-policy: replayed samples) and
the replay buffer's memory, per agent-step and for one holding 1 M
agent-steps (:func:`run_algorithm_benchmark`).

Targets (the learning issue): simulator <= 10% of training time, update >=
35% of the matmul rate, end-to-end >= 2,500 agent-steps/s with the default
model.

On a shared machine one run's figures can move by a fifth, so the command
repeats the measurement (``--repeats``, default 3) and reports the run with
the median update/matmul ratio, every run's ratio and speed beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import tempfile
import time

import torch
import torch.nn.functional as F

from piloc.sim.config import WorldConfig
from piloc.train.config import TrainConfig


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _synchronize(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def matmul_gflops(size: int = 2048, repeats: int = 5, dtype: torch.dtype = torch.float32,
                  device: str = "cpu") -> float:
    """Best-of-``repeats`` ``size x size`` matmul rate in GFLOP/s in ``dtype`` on ``device`` (the CPU: on the current torch threads)."""
    if device == "cuda":
        size = max(size, 8192)  # a 2048^2 product is launch-bound on a GPU
    a = torch.randn(size, size).to(device=device, dtype=dtype)
    b = torch.randn(size, size).to(device=device, dtype=dtype)
    a @ b
    _synchronize(device)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        _synchronize(device)
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


#: Side of the matmul whose rate the update is compared with (in the update's arithmetic).
MATMUL_SIZE = 2048
#: Side of the other arithmetic's matmul, reported for comparison only. Smaller, because
#: without AVX-512 a 2048^2 bfloat16 product runs at 0.3 GFLOP/s (about a minute each):
#: timing it took five of the benchmark's six minutes on the 2-core AMD EPYC.
COMPARISON_MATMUL_SIZE = 512


def _model_name(cfg: TrainConfig) -> str:
    """The network's name in the model config group (egocentric-frontier-hint-bias, egocentric, paper, ...)."""
    from omegaconf import OmegaConf

    from piloc.train.quality import model_label

    return model_label(OmegaConf.structured(cfg.network))


def _machine(cfg: TrainConfig) -> str:
    """The CPU, the torch threads and, for ``train.device=cuda``, the GPU."""
    text = (f"{_cpu_name()}, {os.cpu_count()} logical CPUs, train.torch_threads={cfg.torch_threads}, "
            f"torch {torch.__version__}")
    if cfg.device == "cuda":
        text += f", train.device=cuda ({torch.cuda.get_device_name()})"
    return text


def update_flops_per_sample(model, observation: dict, scalars: torch.Tensor, samples: int = 64
                            ) -> tuple[float, float]:
    """(forward, forward + backward) FLOPs per agent-sample of the update's loss, actor and critic together."""
    from torch.utils.flop_counter import FlopCounterMode

    from piloc.train.device import module_device, moved

    picked = {key: value[:samples] for key, value in observation.items()}
    inputs = moved(model.prepare(picked["grid"], picked.get("pheromone"), picked.get("state"), scalars[:samples]),
                   module_device(model))
    n = picked["grid"].shape[0] * picked["grid"].shape[1]
    with FlopCounterMode(display=False) as forward:
        logits = model.logits_of(inputs)
        value = model.value_of(inputs)
    loss = F.log_softmax(logits, -1).mean() + value.square().mean()
    with FlopCounterMode(display=False) as backward:
        loss.backward()
    model.zero_grad(set_to_none=True)
    return forward.get_total_flops() / n, (forward.get_total_flops() + backward.get_total_flops()) / n


def run_benchmark(train_cfg: TrainConfig | None = None, world_cfg: WorldConfig | None = None,
                  updates: int = 4, warmup: int = 1) -> dict:
    """Train ``warmup + updates`` updates in a temporary folder and measure them.

    Returns a dict of the measured quantities (see :func:`markdown_table`).
    """
    from piloc.train import mappo
    from piloc.train.egocentric import critic_scalars
    from piloc.train.models import build_model
    from piloc.train.validation import ModelPolicy, Validator

    # Validation is timed on its own below, not inside the training updates.
    cfg = dataclasses.replace(train_cfg or TrainConfig(), progress=False, checkpoint_every=10**9, validate_every=0)
    validate_every = (train_cfg or TrainConfig()).validate_every
    precision = mappo.resolve_precision(cfg.precision, cfg.device)
    cfg.total_env_steps = (warmup + updates) * cfg.steps_per_update
    world = world_cfg or WorldConfig()
    marks = {}

    def mark(update, row):
        marks[update] = (time.perf_counter(), row["seconds_simulator"], row["seconds_rollout_forward"],
                         row["seconds_update"])

    with tempfile.TemporaryDirectory() as run_dir:
        mappo.train(cfg, world, run_dir, env_factory=None, on_update=mark)
        threads = torch.get_num_threads()
        torch.set_num_threads(cfg.torch_threads)
        try:
            peaks = {name: matmul_gflops(MATMUL_SIZE if name == precision else COMPARISON_MATMUL_SIZE, dtype=dtype,
                                         device=cfg.device)
                     for name, dtype in (("float32", torch.float32), ("bfloat16", torch.bfloat16))}
            env = mappo.default_env_factory(world, min(cfg.num_envs, 32))
            observation = {key: value.clone() for key, value in env.reset(seed=0).items()}
            for _ in range(world.max_steps // 4):  # a lived-in observation, not a blank one
                env.step(torch.randint(0, 4, (env.batch_size, env.n_agents)))
            observation = {key: value.clone() for key, value in env.observation.items()}
            scalars = critic_scalars(env.sim.targets_found, env.sim.step_count, world.n_targets, world.max_steps)
            model = build_model(cfg.network, observation, world.pheromone_max).to(cfg.device)
            forward_flops, train_flops = update_flops_per_sample(model, observation, scalars)
            validation_seconds = float("nan")
            if validate_every:
                validator = Validator(mappo.default_validation_env_factory(world, cfg.validation_scenarios),
                                      cfg.validation_scenarios, cfg.validation_seed, world.max_steps)
                policy = ModelPolicy(model, 0, mappo.autocast_for(precision, cfg.device))
                validator.run(policy)  # compiles the kernels for this batch size
                validation_seconds = validator.run(policy).seconds
        finally:
            torch.set_num_threads(threads)

    first, last = marks[warmup], marks[warmup + updates]
    wall = last[0] - first[0]
    simulator, rollout_forward, update_time = (last[i] - first[i] for i in (1, 2, 3))
    agent_samples = updates * cfg.steps_per_update * world.n_agents
    update_rate = cfg.epochs * agent_samples * train_flops / update_time / 1e9
    peak = peaks[precision]
    seconds_per_update = wall / updates
    return {
        "machine": _machine(cfg),
        "config": f"num_envs={cfg.num_envs}, rollout_length={cfg.rollout_length}, epochs={cfg.epochs}, "
                  f"minibatches={cfg.minibatches}, model={_model_name(cfg)}, "
                  f"critic_input={cfg.network.critic_input}, precision={precision} (train.precision="
                  f"{cfg.precision}), {world.map_size}x{world.map_size} maps, {world.n_agents} agents",
        "precision": precision,
        "agent_steps_per_s": agent_samples / wall,
        "share_simulator": simulator / wall,
        "share_rollout_forward": rollout_forward / wall,
        "share_update": update_time / wall,
        "share_other": 1.0 - (simulator + rollout_forward + update_time) / wall,
        "forward_mflop_per_sample": forward_flops / 1e6,
        "train_mflop_per_sample": train_flops / 1e6,
        "update_gflops": update_rate,
        "rollout_forward_gflops": agent_samples * forward_flops / rollout_forward / 1e9,
        "matmul_gflops": peak,
        "matmul_gflops_float32": peaks["float32"],
        "matmul_gflops_bfloat16": peaks["bfloat16"],
        "update_vs_matmul": update_rate / peak,
        "validation_seconds": validation_seconds,
        "validation_share": validation_seconds / (validation_seconds + validate_every * seconds_per_update)
        if validate_every else float("nan"),
        "validate_every": validate_every,
    }


def run_algorithm_benchmark(train_cfg: TrainConfig, world_cfg: WorldConfig, algo: str, updates: int = 4,
                            warmup: int = 1) -> dict:
    """Speed of one trainer (``algo``) over ``updates`` timed updates, for :func:`algorithms_table`.

    The off-policy trainers run on the CPU whatever ``train.device`` says; with a
    GPU simulator (``world.backend``) their row says it was skipped.

    Off-policy runs start learning after the warmup updates (``learning_starts`` is
    set to the rows they store), so every timed update includes its gradient steps.
    """
    from piloc.train import mappo
    from piloc.train.replay import ReplayBuffer

    cfg = dataclasses.replace(train_cfg, algo=algo, progress=False, checkpoint_every=10**9, validate_every=0)
    cfg.total_env_steps = (warmup + updates) * cfg.steps_per_update
    world = world_cfg or WorldConfig()
    if algo != "mappo" and world.backend != "cpu":
        return {"algo": algo, "skipped": f"needs world.backend=cpu (this run: {world.backend})"}
    if algo != "mappo":
        cfg.device = "cpu"  # the off-policy trainers keep to the CPU (TrainConfig.validate)
        cfg.precision = "float32" if cfg.precision == "bfloat16" else cfg.precision
        rows = warmup * cfg.rollout_length
        cfg.offpolicy = dataclasses.replace(cfg.offpolicy, learning_starts=max(2, rows),
                                            replay_capacity=max(cfg.offpolicy.replay_capacity, rows + 1))
    marks = {}

    def mark(update, row):
        marks[update] = (time.perf_counter(), row["seconds_update"])

    with tempfile.TemporaryDirectory() as run_dir:
        mappo.train(cfg, world, run_dir, env_factory=None, on_update=mark)
    first, last = marks[warmup], marks[warmup + updates]
    wall, update_time = last[0] - first[0], last[1] - first[1]
    agent_steps = updates * cfg.steps_per_update * world.n_agents
    if algo == "mappo":
        trained, per_step, replay = cfg.epochs * agent_steps, float("nan"), float("nan")
    else:
        trained = updates * cfg.offpolicy.gradient_steps * cfg.offpolicy.batch_size * world.n_agents
        env = mappo.default_env_factory(world, 1)
        buffer = ReplayBuffer(2, env.reset(seed=0))
        per_step = buffer.bytes_per_agent_step()
        replay = per_step * cfg.offpolicy.replay_capacity * cfg.num_envs * world.n_agents
    return {"algo": algo, "agent_steps_per_s": agent_steps / wall, "share_update": update_time / wall,
            "samples_per_s": trained / update_time, "replay_bytes_per_agent_step": per_step,
            "replay_gb": replay / 1e9, "replay_gb_per_million": per_step * 1e6 / 1e9}


def algorithms_table(rows: list[dict], train_cfg: TrainConfig) -> str:
    """The trainers side by side (:func:`run_algorithm_benchmark` rows) as a markdown table."""
    def gb(value: float) -> str:
        return "—" if value != value else f"{value:.2f} GB"

    off = train_cfg.offpolicy
    lines = [f"Off-policy settings: replay_capacity={off.replay_capacity} rows x num_envs={train_cfg.num_envs}, "
             f"gradient_steps={off.gradient_steps} x batch_size={off.batch_size} per update, float32",
             "", "| trainer | end-to-end agent-steps/s | update share | agent-samples trained/s | "
             "replay per agent-step | replay buffer (train.offpolicy) | replay holding 1 M agent-steps |",
             "|---|---|---|---|---|---|---|"]
    for row in rows:
        if "skipped" in row:
            lines.append(f"| {row['algo']} | skipped: {row['skipped']} | | | | | |")
            continue
        per_step = row["replay_bytes_per_agent_step"]
        lines.append(f"| {row['algo']} | {row['agent_steps_per_s']:,.0f} | {100 * row['share_update']:.0f}% | "
                     f"{row['samples_per_s']:,.0f} | {'—' if per_step != per_step else f'{per_step / 1e3:.1f} kB'} | "
                     f"{gb(row['replay_gb'])} | {gb(row['replay_gb_per_million'])} |")
    return "\n".join(lines)


def median_run(runs: list[dict]) -> dict:
    """The run with the median update/matmul ratio (the upper middle one of an even count),
    with every run's ratio and end-to-end speed under ``runs_update_vs_matmul`` and
    ``runs_agent_steps_per_s``, in the order they ran."""
    ordered = sorted(runs, key=lambda run: run["update_vs_matmul"])
    row = dict(ordered[len(ordered) // 2])
    row["runs_update_vs_matmul"] = [run["update_vs_matmul"] for run in runs]
    row["runs_agent_steps_per_s"] = [run["agent_steps_per_s"] for run in runs]
    return row


def markdown_table(result: dict) -> str:
    """The benchmark as a markdown table, with each target and whether it was met."""
    def verdict(ok: bool) -> str:
        return "met" if ok else "MISSED"

    precision = result.get("precision", "float32")
    rows = [
        ("end-to-end training", f"{result['agent_steps_per_s']:,.0f} agent-steps/s", ">= 2,500",
         verdict(result["agent_steps_per_s"] >= 2500)),
        ("simulator share", f"{100 * result['share_simulator']:.1f}%", "<= 10%",
         verdict(result["share_simulator"] <= 0.10)),
        ("rollout forward share", f"{100 * result['share_rollout_forward']:.1f}%", "", ""),
        ("update share", f"{100 * result['share_update']:.1f}%", "", ""),
        ("other (storage, bookkeeping)", f"{100 * result['share_other']:.1f}%", "", ""),
        ("network forward FLOPs / agent-sample", f"{result['forward_mflop_per_sample']:.2f} MFLOP", "", ""),
        ("network fwd+bwd FLOPs / agent-sample", f"{result['train_mflop_per_sample']:.2f} MFLOP", "", ""),
        ("rollout forward rate", f"{result['rollout_forward_gflops']:.1f} GFLOP/s", "", ""),
        ("update rate", f"{result['update_gflops']:.1f} GFLOP/s", "", ""),
        (f"dense {precision} matmul rate ({MATMUL_SIZE}^2, same threads)", f"{result['matmul_gflops']:.1f} GFLOP/s",
         "", ""),
        (f"update / {precision} matmul", f"{100 * result['update_vs_matmul']:.0f}%", ">= 35%",
         verdict(result["update_vs_matmul"] >= 0.35)),
    ]
    other = "bfloat16" if precision == "float32" else "float32"
    if f"matmul_gflops_{other}" in result:
        rows.append((f"dense {other} matmul rate ({COMPARISON_MATMUL_SIZE}^2, for comparison)",
                     f"{result[f'matmul_gflops_{other}']:.1f} GFLOP/s", "", ""))
    if result.get("validate_every"):
        rows.append(("one validation (train.validation_scenarios)", f"{result['validation_seconds']:.1f} s", "", ""))
        rows.append((f"validation share at validate_every={result['validate_every']}",
                     f"{100 * result['validation_share']:.1f}%", "", ""))
    lines = [f"Machine: {result['machine']}", f"Config: {result['config']}"]
    if len(result.get("runs_update_vs_matmul", [])) > 1:
        ratios = ", ".join(f"{100 * r:.0f}%" for r in result["runs_update_vs_matmul"])
        speeds = ", ".join(f"{v:,.0f}" for v in result["runs_agent_steps_per_s"])
        lines.append(f"Runs: {len(result['runs_update_vs_matmul'])}; the table is the one with the median "
                     f"update/matmul ratio (all runs: {ratios}; agent-steps/s: {speeds})")
    lines += ["", "| quantity | measured | target | |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


def run_config(overrides=()) -> tuple[TrainConfig, WorldConfig]:
    """The ``piloc`` experiment's train and world settings (its model group included) with ``overrides``.

    The benchmark measures what ``piloc train piloc`` trains: the experiment
    config picks the default model, which the bare :class:`TrainConfig` does
    not know (its network defaults are the plain ``egocentric`` model's).
    """
    from piloc.config import load_config, train_config, world_config

    config = load_config("piloc", list(overrides))
    return train_config(config), world_config(config)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m piloc.train.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=4, help="timed updates (default 4)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed updates first (default 1)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="measurements in a row; the table is the median one (default 3)")
    parser.add_argument("--algos", metavar="LIST",
                        help="also compare trainers, e.g. mappo,qmix,masac (speed, samples trained, replay memory)")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="overrides of the piloc experiment, e.g. model=egocentric or train.epochs=2")
    args = parser.parse_args(argv)
    from piloc.train.config import ALGOS

    algos = [name for name in (args.algos or "").split(",") if name]
    unknown = [name for name in algos if name not in ALGOS]
    if unknown:
        parser.error(f"--algos: unknown trainer {unknown[0]!r}; choose from {', '.join(ALGOS)}")
    for name in ("updates", "warmup", "repeats"):
        # At least one warmup update: the first one compiles kernels and allocates buffers.
        if getattr(args, name) < 1:
            parser.error(f"--{name}={getattr(args, name)} must be at least 1")
    train_cfg, world_cfg = run_config(args.overrides)
    runs = [run_benchmark(train_cfg, world_cfg, args.updates, args.warmup) for _ in range(args.repeats)]
    print(markdown_table(median_run(runs)))
    if algos:
        rows = []
        for algo in algos:  # the median run of each trainer by end-to-end speed
            measured = sorted((run_algorithm_benchmark(train_cfg, world_cfg, algo, args.updates, args.warmup)
                               for _ in range(args.repeats)), key=lambda row: row.get("agent_steps_per_s", 0))
            rows.append(measured[len(measured) // 2])
        print()
        print(algorithms_table(rows, train_cfg))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
