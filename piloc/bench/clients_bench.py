"""``piloc bench clients``: the batched env beside the TorchRL env over it, on the same actions.

For each batch size ``B`` (default 1024; 2 agents, the shipped training
maps, uniform random actions, one process) three ways to step piloc, timed
in alternating blocks so that all three see the same stretch of a machine
whose speed drifts:

* ``PilocEnv``: :meth:`piloc.env.PilocEnv.step` as it is; its observation
  is the simulator's live buffers, rewritten by the next step;
* ``PilocEnv + copy``: the same plus one copy of the observation
  (``grid``, ``pheromone``, ``state``), what any client that keeps a step's
  data (a rollout, a replay) must add;
* ``PilocTorchRLEnv``: TorchRL's ``step_and_maybe_reset`` on
  :class:`piloc.env.torchrl_env.PilocTorchRLEnv`, which makes that copy,
  computes the action mask and builds the step's TensorDict.

Each row gives the median over ``--repeats`` blocks of ``--steps`` steps,
in agent-steps per second, and the TorchRL env's speed as a share of each
of the other two. ``--targets`` sets ``world.n_targets`` (default 6): a
random walk seldom finds six targets, so its episodes end together at the
step limit and few steps end any; with one target most steps end some
episodes, as under a trained policy, and each such step makes the TorchRL
env copy the observation a second time (:mod:`piloc.env.torchrl_env`).
The last column counts the timed steps of the TorchRL env in which some
episode ended.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def measure(batch: int, steps: int, repeats: int, targets: int = 6) -> dict:
    """One row of the table for ``batch`` environments with ``targets`` targets each."""
    import torch

    from piloc.env.torchrl_env import PilocTorchRLEnv
    from piloc.maps import load_dungeon
    from piloc.sim.config import WorldConfig

    native = PilocTorchRLEnv(batch, maps=load_dungeon("train"), world=WorldConfig(n_targets=targets))
    env = native.piloc_env
    agents = env.n_agents
    generator = torch.Generator().manual_seed(0)
    actions = [torch.randint(0, 4, (batch, agents), generator=generator) for _ in range(steps)]

    def plain():
        for step_actions in actions:
            env.step(step_actions)

    def with_copy():
        for step_actions in actions:
            observation = env.step(step_actions)[0]
            {key: value.clone() for key, value in observation.items()}

    tensordict = native.reset()
    steps_with_ends = 0

    def through_torchrl():
        nonlocal tensordict, steps_with_ends
        for step_actions in actions:
            tensordict.set(("agents", "action"), step_actions)
            step, tensordict = native.step_and_maybe_reset(tensordict)
            steps_with_ends += bool(step["next", "done"].any())

    ways = {"plain": plain, "copy": with_copy, "torchrl": through_torchrl}
    env.reset(seed=0)
    for run in ways.values():  # warm-up: compile, fault the pages in
        run()
    seconds = {name: [] for name in ways}
    steps_with_ends = 0  # count the timed blocks only, not the warm-up
    for _ in range(repeats):
        for name, run in ways.items():
            start = time.perf_counter()
            run()
            seconds[name].append(time.perf_counter() - start)
    rate = {name: batch * agents * steps / float(np.median(times)) for name, times in seconds.items()}
    return {"batch": batch, "agents": agents, "targets": targets,
            **{f"{name}_agent_steps_per_s": value for name, value in rate.items()},
            "torchrl_over_plain": rate["torchrl"] / rate["plain"], "torchrl_over_copy": rate["torchrl"] / rate["copy"],
            "steps_with_ends": f"{steps_with_ends}/{repeats * steps}"}


def format_table(rows: list[dict]) -> str:
    lines = ["| B | targets | PilocEnv | PilocEnv + copy | PilocTorchRLEnv | TorchRL / PilocEnv "
             "| TorchRL / (PilocEnv + copy) | TorchRL steps ending episodes |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['batch']:,} | {row['targets']} | {row['plain_agent_steps_per_s']:,.0f} "
                     f"| {row['copy_agent_steps_per_s']:,.0f} | {row['torchrl_agent_steps_per_s']:,.0f} "
                     f"| {row['torchrl_over_plain']:.2f} | {row['torchrl_over_copy']:.2f} | {row['steps_with_ends']} |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024], help="batch sizes B (default 1024)")
    parser.add_argument("--steps", type=int, default=20, help="steps per timed block (default 20)")
    parser.add_argument("--repeats", type=int, default=7, help="timed blocks per way (default 7)")
    parser.add_argument("--targets", type=int, nargs="+", default=[6],
                        help="world.n_targets, one row per value and size (default 6; 1 ends episodes in most steps)")


def run(args: argparse.Namespace) -> int:
    from piloc.bench.sim_bench import machine_line

    for name in ("steps", "repeats"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be at least 1, got {getattr(args, name)}")
    if any(size < 1 for size in args.sizes):
        raise ValueError(f"--sizes must be positive, got {args.sizes}")
    if any(targets < 1 for targets in args.targets):
        raise ValueError(f"--targets must be positive, got {args.targets}")
    rows = [measure(size, args.steps, args.repeats, targets) for size in args.sizes for targets in args.targets]
    print(machine_line())
    print(format_table(rows))
    return 0
