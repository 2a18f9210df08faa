"""Bound kernel launches against Taichi's public call path."""

import numpy as np
import pytest
import torch

from piloc.env import PilocEnv
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig
from piloc.sim.launch import PLAIN_LAUNCH_VARIABLE


def make_env(monkeypatch, plain: bool) -> PilocEnv:
    monkeypatch.setenv(PLAIN_LAUNCH_VARIABLE, "1" if plain else "0")
    config = WorldConfig(n_agents=3, n_targets=4, max_steps=25)
    return PilocEnv(config, load_dungeon("test").subset(range(20)), batch_size=4)


def test_bound_and_plain_launches_give_the_same_worlds(monkeypatch):
    bound, plain = make_env(monkeypatch, plain=False), make_env(monkeypatch, plain=True)
    assert bound.sim._move.is_bound and bound.sim._sense_merge_observe.is_bound and bound.sim._reset.is_bound
    assert not plain.sim._move.is_bound
    bound.reset(seed=11)
    plain.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(60):  # crosses auto-resets, so the reset kernel runs bound too
        actions = torch.from_numpy(rng.integers(0, 4, size=(4, 3)))
        _, reward_bound, *_ = bound.step(actions)
        _, reward_plain, *_ = plain.step(actions)
        assert torch.equal(reward_bound, reward_plain)
    for name, value in vars(bound.sim).items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, getattr(plain.sim, name)), f"simulator tensor {name} differs"


def test_a_varying_argument_of_another_shape_is_refused(monkeypatch):
    env = make_env(monkeypatch, plain=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"argument 0 of move must be .*\(4, 3\)"):
        env.sim.move(torch.zeros(4, 2, dtype=torch.int32), env.active)
