"""Bound kernel launches against Taichi's public call path."""

import time

import numpy as np
import pytest
import torch

from piloc.config import load_config
from piloc.env import PilocEnv
from piloc.env.build import make_env
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig
from piloc.sim.launch import BOUND_LAUNCH_VARIABLE


def launch_env(monkeypatch, plain: bool) -> PilocEnv:
    monkeypatch.setenv(BOUND_LAUNCH_VARIABLE, "0" if plain else "1")
    config = WorldConfig(n_agents=3, n_targets=4, max_steps=25)
    return make_env(load_config("piloc"), 4, world=config, maps=load_dungeon("test").subset(range(20)))


def test_bound_and_plain_launches_give_the_same_worlds(monkeypatch):
    bound, plain = launch_env(monkeypatch, plain=False), launch_env(monkeypatch, plain=True)
    assert bound.sim._step.is_bound and bound.sim._reset.is_bound
    assert not plain.sim._step.is_bound and not plain.sim._reset.is_bound
    bound.reset(seed=11)
    plain.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(60):  # crosses auto-resets, so the reset kernel runs bound too
        actions = torch.from_numpy(rng.integers(0, 4, size=(4, 3)))
        _, reward_bound, *_ = bound.step(actions)
        _, reward_plain, *_ = plain.step(actions)
        assert torch.equal(reward_bound, reward_plain)
    plain_state = plain.sim.state_dict()
    for name, value in bound.sim.state_dict().items():
        assert torch.equal(value, plain_state[name]), f"simulator tensor {name} differs"


def test_a_varying_argument_of_another_shape_is_refused(monkeypatch):
    env = launch_env(monkeypatch, plain=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"argument 0 of step must be .*\(4, 3\)"):
        env.sim.move(torch.zeros(4, 2, dtype=torch.int32), env.active)


def in_lockstep(first: PilocEnv, second: PilocEnv, seed: int, steps: int):
    """Reset both envs with ``seed`` and step them with the same random actions; yields both step outputs."""
    first.reset(seed=seed)
    second.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        actions = torch.from_numpy(rng.integers(0, 4, size=(first.batch_size, first.n_agents)))
        yield first.step(actions), second.step(actions)


def test_fused_range_step_matches_move_links_sense(monkeypatch):
    """A comm strategy with ``range_links`` takes the one-kernel step; results are the same."""
    fused, split = launch_env(monkeypatch, plain=False), launch_env(monkeypatch, plain=False)
    split.comm.range_links = None  # the same strategy, through move, links() and sense
    assert fused.comm.range_links == fused.config.comm_range
    linked_steps = 0
    for (_, reward_fused, _, _, info_fused), (_, reward_split, _, _, info_split) in in_lockstep(fused, split, 5, 60):
        assert torch.equal(reward_fused, reward_split)
        assert torch.equal(info_fused["messages"], info_split["messages"])
        linked_steps += int(info_fused["messages"].sum() > 0)
    assert linked_steps > 5, "agents should have been in range on several steps"
    split_state = split.sim.state_dict()
    for name, value in fused.sim.state_dict().items():
        if name != "links":  # the link buffer: the fused step writes it, the split one passes its own
            assert torch.equal(value, split_state[name]), f"simulator tensor {name} differs"


def test_the_kernel_tally_matches_the_reference_formula_and_the_torch_cost(monkeypatch):
    """Reward, messages, found targets and episode ends counted by the step kernel equal
    the reference's reward formula on the step's quantities, CommStrategy.cost and the targets."""
    from piloc.contract.api import CommStrategy
    from piloc.sim.reference import fused_reward

    fast, slow = launch_env(monkeypatch, plain=False), launch_env(monkeypatch, plain=False)

    class CountedInTorch(type(slow.comm)):
        def cost(self, links):  # overridden, so the env calls it instead of reading the kernel's count
            return CommStrategy.cost(self, links)

    counted = CountedInTorch(slow.comm.comm_range, slow.sim)
    counted.message_bytes = slow.comm.message_bytes
    slow.comm = counted
    assert fast.comm.counts_links and not slow.comm.counts_links
    coefficients = fast.sim.reward_coefficients.numpy()
    ends = 0
    for fast_out, slow_out in in_lockstep(fast, slow, 8, 70):
        _, reward_fast, terminated_fast, truncated_fast, info_fast = fast_out
        _, reward_slow, terminated_slow, truncated_slow, info_slow = slow_out
        expected = fused_reward({key: value.numpy() for key, value in fast.sim.quantities().items()}, coefficients)
        # The env has auto-reset ended episodes; their rewards were computed before that.
        running = ~(terminated_fast | truncated_fast)
        np.testing.assert_array_equal(reward_fast.numpy()[running.numpy()], expected[running.numpy()])
        assert torch.equal(reward_fast, reward_slow)
        assert torch.equal(terminated_fast, terminated_slow) and torch.equal(truncated_fast, truncated_slow)
        targets = fast.sim.targets[..., 2]
        assert torch.equal(fast.sim.targets_found[running], (targets == 1).sum(dim=1, dtype=torch.int32)[running])
        for key in ("messages", "bytes", "targets_found"):
            assert torch.equal(info_fast[key], info_slow[key]), key
        assert torch.equal(fast.episode_return, slow.episode_return)
        ends += int((terminated_fast | truncated_fast).sum())
    assert ends >= 4, "the rollout should cross auto-resets"


def test_the_simulator_times_its_kernel_launches():
    env = make_env(load_config("piloc"), 4, world=WorldConfig(), maps=load_dungeon("train"))
    env.reset(seed=0)
    before = env.sim.kernel_seconds
    start = time.perf_counter()
    env.step(torch.zeros((4, 2), dtype=torch.int64))
    elapsed = time.perf_counter() - start
    spent = env.sim.kernel_seconds - before
    assert 0 < spent < elapsed, "the step's kernels take part of env.step, never more"


def test_bound_launches_check_themselves_and_bind_only_for_the_pinned_taichi(monkeypatch):
    from piloc.sim import launch

    assert launch.bound_path_works(), "the probe kernel writes the same both ways on this Taichi"
    launch.bound_path_works.cache_clear()
    monkeypatch.setattr(launch, "_taichi_version", lambda: (1, 7, 5))
    try:
        assert not launch.bound_path_works()
        env = launch_env(monkeypatch, plain=False)
        assert not env.sim._step.is_bound, "another Taichi version takes the public path"
    finally:
        launch.bound_path_works.cache_clear()


def test_a_failing_bound_launch_falls_back_to_the_public_path(monkeypatch):
    env = launch_env(monkeypatch, plain=False)
    reference = launch_env(monkeypatch, plain=True)
    assert env.sim._step.is_bound

    def broken(values):
        raise RuntimeError("internals changed")

    monkeypatch.setattr(env.sim._step, "_launch_bound", broken)
    actions = torch.ones((4, 3), dtype=torch.int64)
    with pytest.warns(RuntimeWarning, match="bound launch of step failed"):
        env.reset(seed=2)  # the reset's sensing is the first launch of the step kernel
    reference.reset(seed=2)
    _, reward, *_ = env.step(actions)
    _, expected, *_ = reference.step(actions)
    assert not env.sim._step.is_bound and torch.equal(reward, expected)


def test_launches_take_the_public_path_unless_bound_launches_are_asked_for(monkeypatch):
    monkeypatch.delenv(BOUND_LAUNCH_VARIABLE, raising=False)
    env = make_env(load_config("piloc"), 2, world=WorldConfig(), maps=load_dungeon("test").subset(range(5)))
    assert not env.sim._step.is_bound and not env.sim._reset.is_bound
