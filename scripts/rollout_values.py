"""Time the rollout's forward passes with the critic at every step against the critic after the rollout.

MAPPO's rollout needs the actor to act; the critic's values are only read
once the rollout is over (advantages). `piloc.train.mappo` therefore runs the
critic after the rollout on several stored steps at once
(`mappo.rollout_values`). This plays rollouts of one environment stream,
alternating the two ways within one process so that both see the same machine
state, and prints the median forward time per rollout of each:

    python scripts/rollout_values.py --rollouts 12

docs/explanation/performance.md ("Values after the rollout") reports what it measured.
"""

import argparse
import os
import statistics
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import torch  # noqa: E402

from piloc.train import mappo  # noqa: E402
from piloc.train.bench import run_config  # noqa: E402
from piloc.train.egocentric import critic_scalars  # noqa: E402
from piloc.train.models import build_model  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=12, help="rollouts each way (default 12)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2, as bench train)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg, world = run_config()
    envs, steps = cfg.num_envs, cfg.rollout_length
    env = mappo.default_env_factory(world, envs)
    observation = env.reset(seed=0)
    model = build_model(cfg.network, observation, world.pheromone_max).eval()
    generator = torch.Generator().manual_seed(0)

    def prepared(source):
        return model.prepare(source["grid"], source.get("pheromone"), source.get("state"),
                             critic_scalars(env.sim.targets_found, env.sim.step_count, world.n_targets,
                                            world.max_steps))

    storage = {key: torch.zeros((steps, *value.shape), dtype=value.dtype)
               for key, value in prepared(observation).items()}
    values = torch.zeros((steps, envs, world.n_agents))

    def rollout(after: bool) -> float:
        """Seconds of forward passes in one rollout: the critic per step, or after the rollout (``after``)."""
        nonlocal observation
        seconds = 0.0
        for t in range(steps):
            tick = time.perf_counter()
            inputs = prepared(observation)
            for key, value in inputs.items():
                storage[key][t].copy_(value)
            with torch.no_grad():
                if not after:
                    values[t] = model.value_of(inputs)
                probabilities = torch.softmax(model.logits_of(inputs), dim=-1).reshape(-1, 4)
            actions = torch.multinomial(probabilities, 1, generator=generator).reshape(envs, world.n_agents)
            seconds += time.perf_counter() - tick
            observation = env.step(actions)[0]
        if after:
            tick = time.perf_counter()
            with torch.no_grad():
                values.copy_(mappo.rollout_values(model, storage))
            seconds += time.perf_counter() - tick
        return seconds

    times = {False: [], True: []}
    for _ in range(args.rollouts + 1):
        for after in (False, True):
            times[after].append(rollout(after))
    for after, name in ((False, "critic at every step"), (True, "critic after the rollout")):
        # The first rollout of each warms the kernels up and is not counted.
        print(f"{name}: median {1000 * statistics.median(times[after][1:]):.1f} ms of forward passes per rollout "
              f"of {steps} steps x {envs} envs")


if __name__ == "__main__":
    main()
