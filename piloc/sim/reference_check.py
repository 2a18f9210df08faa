"""The Taichi kernels against the numpy reference, step by step, on any backend.

The test suite runs these checks on the CPU (``tests/test_sim_reference.py``);
``python -m piloc.sim.reference_check --backend cuda`` runs the same cases
on a GPU (``scripts/gpu-check.sh``) and prints one line per case. Every
world field and observation is compared after every step: integers exactly,
pheromone to 1e-5.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

#: (agents, view radius, comm range, batch) of the standard cases, on 40 test-split dungeon maps.
CASES = [
    (1, 5.0, 10.0, 3),
    (2, 5.0, 10.0, 3),
    (2, 3.0, 4.0, 3),
    (2, 7.5, 0.0, 2),
    (5, 5.0, 10.0, 2),
    (5, 4.0, 25.0, 2),
]


def _host(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy()


def assert_same_world(env, ref, when: str) -> None:
    """Every per-environment array of the simulator equals the reference's (AssertionError naming it)."""
    sim = env.sim
    assert np.array_equal(_host(sim.positions), ref.agent_pos), f"agent cells differ {when}"
    assert np.array_equal(_host(sim.targets[..., :2]), ref.target_pos), f"target cells differ {when}"
    assert np.array_equal(_host(sim.targets[..., 2]), ref.target_found), f"found targets differ {when}"
    assert np.array_equal(_host(sim.known), ref.known), f"obstacle maps differ {when}"
    assert np.array_equal(_host(sim.last_seen), ref.last_seen), f"last-seen steps differ {when}"
    assert np.array_equal(_host(sim.history), ref.history), f"position histories differ {when}"
    assert np.array_equal(_host(sim.step_count), ref.t), f"step counts differ {when}"
    np.testing.assert_allclose(_host(sim.pheromone), ref.pheromone, rtol=1e-5, atol=1e-6,
                               err_msg=f"pheromone differs {when}")


def assert_same_observation(obs: dict, ref_obs: dict, when: str) -> None:
    """The env's observation equals the reference's."""
    assert np.array_equal(_host(obs["grid"]), ref_obs["grid"]), f"grid observations differ {when}"
    assert np.array_equal(_host(obs["state"]), ref_obs["state"]), f"global states differ {when}"
    np.testing.assert_allclose(_host(obs["pheromone"]), ref_obs["pheromone"], rtol=1e-5, atol=1e-6,
                               err_msg=f"pheromone windows differ {when}")


def roll_both(config, grids: np.ndarray, batch: int, seed: int, steps: int, on_step=None) -> tuple[int, int]:
    """Step the kernels and the reference side by side, checking everything at every step.

    The kernels run on ``config.backend``. ``on_step(env)``, if given, runs
    after each step's checks. Returns the number of episodes that ended and
    the longest episode step reached.
    """
    from piloc.config import load_config
    from piloc.env import seeds_for
    from piloc.env.build import make_env
    from piloc.sim.reference import ReferenceWorld

    env = make_env(load_config("piloc"), batch, world=config, maps=grids)
    ref = ReferenceWorld(config, grids)
    obs = env.reset(seed=seed)
    ref_obs = ref.reset([s & 0xFFFFFFFF for s in seeds_for(seed, batch).tolist()])
    assert_same_observation(obs, ref_obs, "after reset")
    rng = np.random.default_rng(config.n_agents)
    episodes_ended = longest = 0
    for t in range(steps):
        actions = rng.integers(0, 4, size=(batch, config.n_agents))
        obs, reward, terminated, truncated, _ = env.step(torch.from_numpy(actions).to(env.device))
        out = ref.step(actions)
        when = f"at step {t}"
        np.testing.assert_allclose(_host(reward), out["reward"], rtol=1e-5, atol=1e-5, err_msg=f"rewards {when}")
        assert np.array_equal(_host(terminated), out["terminated"]), f"terminated differs {when}"
        assert np.array_equal(_host(truncated), out["truncated"]), f"truncated differs {when}"
        assert_same_observation(obs, out["obs"], when)
        assert_same_world(env, ref, when)
        episodes_ended += int((out["terminated"] | out["truncated"]).sum())
        longest = max(longest, int(ref.t.max()))
        if on_step is not None:
            on_step(env)
    return episodes_ended, longest


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="cpu", help="cpu, cuda or vulkan (default: cpu)")
    parser.add_argument("--steps", type=int, default=220, help="steps per case (default: 220)")
    args = parser.parse_args(argv)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from piloc.maps import load_dungeon
    from piloc.sim.config import WorldConfig

    maps = load_dungeon("test").subset(range(40))
    print("| backend | agents | view radius | comm range | batch | steps | episodes ended | result | seconds |")
    print("|---|---|---|---|---|---|---|---|---|")
    failures = 0
    for agents, radius, comm, batch in CASES:
        config = WorldConfig(n_agents=agents, n_targets=6, view_radius=radius, comm_range=comm, max_steps=60,
                             backend=args.backend)
        started = time.perf_counter()
        try:
            ended, _ = roll_both(config, maps.grids, batch, seed=1000 + agents, steps=args.steps)
            result = "same"
        except AssertionError as error:
            ended, result = "-", f"DIFFERS: {str(error).splitlines()[0]}"
            failures += 1
        print(f"| {args.backend} | {agents} | {radius} | {comm} | {batch} | {args.steps} | {ended} | {result} | "
              f"{time.perf_counter() - started:.1f} |")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
