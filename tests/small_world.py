"""A small world the trainer tests share: four rooms on a 12x12 map, a tiny network, a random-walk yardstick."""

import numpy as np
import torch

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.sim.config import WorldConfig
from piloc.train.config import EgocentricModelConfig, NetworkConfig

# Four rooms joined by doors: random walks bump into walls and miss targets.
FOUR_ROOMS = """
############
#....#.....#
#....#.....#
#..........#
#....#.....#
###.####.###
#....#.....#
#....#.....#
#..........#
#....#.....#
#....#.....#
############
"""
MAPS = np.array([[c == "." for c in line] for line in FOUR_ROOMS.strip().splitlines()])[None]
WORLD = WorldConfig(map_size=12, n_targets=2, max_steps=30)
TINY_NET = NetworkConfig(egocentric=EgocentricModelConfig(local_radius=4, local_channels=(8, 8), local_strides=(1, 2),
                                                          coarse_window=5, coarse_channels=(8,), coarse_strides=(2,),
                                                          features=32, hidden=32))


def tiny_env(world, batch_size):
    return make_env(load_config("piloc"), batch_size, world=world, maps=MAPS)


class Killed(Exception):
    pass


def straight_and_resumed(config, run_root, env_factory, kill_at: int = 3):
    """Train ``config`` once straight, once killed after update ``kill_at`` and resumed; both final checkpoints.

    Returns ``(straight, resumed)``, the ``checkpoint.pt`` dicts of
    ``run_root/straight`` and ``run_root/resumed``.
    """
    import pytest

    from piloc.train.mappo import train

    train(config, WORLD, run_root / "straight", env_factory=env_factory)

    def kill(update, row):
        if update == kill_at:
            raise Killed

    with pytest.raises(Killed):
        train(config, WORLD, run_root / "resumed", env_factory=env_factory, on_update=kill)
    train(config, WORLD, run_root / "resumed", resume=True, env_factory=env_factory)
    return tuple(torch.load(run_root / name / "checkpoint.pt", weights_only=False) for name in ("straight", "resumed"))


def mean_return(policy, batch=64, seed=12345):
    env = make_env(load_config("piloc"), batch, world=WORLD, maps=MAPS, autoreset=False)
    observation = env.reset(seed=seed)
    total = torch.zeros(batch)
    generator = torch.Generator().manual_seed(0)
    for _ in range(WORLD.max_steps):
        observation, reward, _, _, info = env.step(policy(observation, generator))
        total += reward.sum(dim=1)
    return total.mean().item(), info["targets_found"].float().mean().item()
