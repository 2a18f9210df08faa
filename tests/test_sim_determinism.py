"""Same seed, same trajectory: across runs, Taichi thread counts and batch positions."""

import os
import subprocess
import sys

import numpy as np
import torch

from piloc.config import load_config
from piloc.env import PilocEnv
from piloc.env.build import make_env
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig

TRAJECTORY_SCRIPT = """
import hashlib, sys, numpy as np, torch
from piloc.env.build import make_env
from piloc.config import load_config
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig
env = make_env(load_config("piloc"), 16, world=WorldConfig(max_steps=40), maps=load_dungeon("test").subset(range(50)),
               threads=int(sys.argv[1]))
obs = env.reset(seed=3)
rng = np.random.default_rng(0)
digest = hashlib.sha256()
for _ in range(120):
    obs, reward, terminated, truncated, _ = env.step(torch.from_numpy(rng.integers(0, 4, (16, 2))))
    for tensor in (obs["grid"], obs["pheromone"], obs["state"], reward, terminated, truncated):
        digest.update(tensor.numpy().tobytes())
print(digest.hexdigest())
"""


def trajectory_digest(threads: int) -> str:
    env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
    result = subprocess.run([sys.executable, "-c", TRAJECTORY_SCRIPT, str(threads)], env=env,
                            capture_output=True, text=True, check=True, timeout=600)
    return result.stdout.strip().splitlines()[-1]


def test_trajectories_are_identical_with_one_or_two_taichi_threads():
    assert trajectory_digest(1) == trajectory_digest(2)


def rollout(env: PilocEnv, seeds, actions_for, steps: int, env_index: int) -> list[bytes]:
    """Bytes of everything environment ``env_index`` returns, step by step."""
    obs = env.reset(seed=seeds)
    records = [b"".join(obs[k][env_index].numpy().tobytes() for k in obs)]
    for t in range(steps):
        obs, reward, terminated, truncated, _ = env.step(actions_for(t))
        parts = [obs[k][env_index].numpy().tobytes() for k in obs]
        parts += [reward[env_index].numpy().tobytes(), bytes([bool(terminated[env_index]), bool(truncated[env_index])])]
        records.append(b"".join(parts))
    return records


def test_an_environment_does_not_depend_on_its_batch_position():
    maps = load_dungeon("test").subset(range(30))
    config = WorldConfig(max_steps=30)
    rng = np.random.default_rng(5)
    own_actions = rng.integers(0, 4, (100, 2))
    alone = rollout(make_env(load_config("piloc"), 1, world=config, maps=maps), [12345],
                    lambda t: torch.from_numpy(own_actions[t][None]), 100, 0)
    others = rng.integers(0, 4, (100, 4, 2))

    def batched_actions(t):
        actions = others[t].copy()
        actions[2] = own_actions[t]
        return torch.from_numpy(actions)

    batched = rollout(make_env(load_config("piloc"), 4, world=config, maps=maps), [7, 8, 12345, 9], batched_actions, 100, 2)
    assert alone == batched


def test_same_seed_gives_the_same_trajectory_and_another_seed_does_not():
    maps = load_dungeon("test").subset(range(30))
    env = make_env(load_config("piloc"), 3, world=WorldConfig(max_steps=30), maps=maps)
    actions = torch.from_numpy(np.random.default_rng(1).integers(0, 4, (80, 3, 2)))
    first = rollout(env, 11, lambda t: actions[t], 80, 1)
    again = rollout(env, 11, lambda t: actions[t], 80, 1)
    other = rollout(env, 12, lambda t: actions[t], 80, 1)
    assert first == again
    assert first != other


def test_episodes_after_autoreset_draw_new_maps_and_placements():
    maps = load_dungeon("test").subset(range(200))
    env = make_env(load_config("piloc"), 1, world=WorldConfig(max_steps=5), maps=maps)
    env.reset(seed=0)
    seen_maps = {int(env.sim.env_info[0, 0])}
    for _ in range(10 * 5):
        env.step(torch.zeros((1, 2), dtype=torch.int64))
        seen_maps.add(int(env.sim.env_info[0, 0]))
    assert len(seen_maps) >= 8
