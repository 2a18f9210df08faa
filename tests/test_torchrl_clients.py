"""TorchRL as a real client: its PettingZoo wrapper over PilocParallelEnv, across episode ends."""

import pytest
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from piloc.env.pettingzoo import PilocParallelEnv
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig

MAX_STEPS = 20


def wrapped():
    env = PilocParallelEnv(WorldConfig(max_steps=MAX_STEPS), load_dungeon("test").grids[:8])
    return PettingZooWrapper(env=env, use_mask=True, categorical_actions=True, seed=0)


def test_the_wrapper_checks_its_specs_and_rolls_out_across_episode_ends():
    env = wrapped()
    check_env_specs(env)
    rollout = env.rollout(3 * MAX_STEPS + 5, break_when_any_done=False)
    group = rollout["agent"]
    assert group["observation", "grid"].shape == (3 * MAX_STEPS + 5, 2, 3, 60, 60)
    done = rollout["next", "done"].squeeze(-1)
    assert done.sum() == 3, "three episodes ended and the wrapper reset after each"
    lengths = rollout["next", "agent", "info", "episode_length"][done]
    assert torch.all(lengths == MAX_STEPS)
    # TorchRL picks up "action_mask" by name: its random actions keep to the allowed moves.
    chosen = group["action_mask"].gather(-1, group["action"].unsqueeze(-1)).squeeze(-1)
    assert chosen.all()
    assert not group["action_mask"].all(), "the mask refused some moves along the walls"


def test_the_torchrl_how_to_runs_as_written(capsys):
    from test_tutorials import DOCS, blocks

    page = DOCS / "how-to" / "torchrl.md"
    namespace = {"__name__": "__how_to__"}
    ran = 0
    for index, (language, _, body) in enumerate(blocks(page)):
        if language == "python":
            exec(compile(body, f"{page.name} block {index}", "exec"), namespace)
            ran += 1
    assert ran == 5
    out = capsys.readouterr().out
    assert "3 episodes ended, after [40, 40, 40] steps" in out
    assert "every random action was an allowed move: True" in out
    assert "torch.Size([3, 4, 60, 60]) torch.uint8" in out
    assert "torch.Size([16, 100]) torch.Size([16, 100, 2, 1])" in out and "32 episodes ended" in out
    assert out.count("iteration ") == 3


# ============================================================ the native batched env
def native_and_twin(batch=4, max_steps=12):
    from piloc.config import load_config
    from piloc.env.build import make_env
    from piloc.env.torchrl_env import PilocTorchRLEnv

    world, maps = WorldConfig(max_steps=max_steps), load_dungeon("test").grids[:8]
    native = PilocTorchRLEnv(batch, world=world, maps=maps, seed=5)
    twin = make_env(load_config("piloc"), batch, world=world, maps=maps)
    return native, twin


def test_the_native_env_checks_its_specs():
    native, _ = native_and_twin()
    check_env_specs(native)
    assert native.batch_size == (4,)
    assert native.full_action_spec["agents", "action"].shape == (4, 2)
    assert native.full_observation_spec["state"].shape == (4, 4, 60, 60)


def test_the_native_env_steps_exactly_as_the_batched_env_across_auto_resets():
    native, twin = native_and_twin()
    rollout = native.rollout(30, break_when_any_done=False)
    observation = twin.reset(seed=5)
    for t in range(30):
        # What the native env showed before the step is the batched env's live observation...
        assert torch.equal(rollout["agents", "observation", "grid"][:, t], observation["grid"])
        assert torch.equal(rollout["state"][:, t], observation["state"])
        observation, reward, terminated, truncated, info = twin.step(rollout["agents", "action"][:, t])
        # ...and what it showed after: the step's observation, the last one of a finished episode.
        expected = {key: value.clone() for key, value in observation.items()}
        final = info.get("final")
        if final is not None:
            for key in expected:
                expected[key][final["env_ids"]] = final["observation"][key]
        assert torch.equal(rollout["next", "agents", "observation", "grid"][:, t], expected["grid"])
        assert torch.equal(rollout["next", "agents", "observation", "pheromone"][:, t], expected["pheromone"])
        assert torch.equal(rollout["next", "state"][:, t], expected["state"])
        assert torch.equal(rollout["next", "agents", "reward"][:, t, :, 0], reward)
        assert torch.equal(rollout["next", "terminated"][:, t, 0], terminated)
        assert torch.equal(rollout["next", "truncated"][:, t, 0], truncated)
    assert rollout["next", "done"].sum() >= 8, "the rollout crossed two episode ends in every world"
    chosen = rollout["agents", "action_mask"].gather(-1, rollout["agents", "action"].unsqueeze(-1))
    assert chosen.all(), "random actions keep to the masked action spec"


def test_the_native_env_refuses_autoreset_off():
    from piloc.env.torchrl_env import PilocTorchRLEnv

    with pytest.raises(ValueError, match="autoreset cannot be set"):
        PilocTorchRLEnv(2, autoreset=False)


def test_the_native_env_restarts_finished_worlds_as_torchrl_generic_reset_does():
    from torchrl.envs import EnvBase

    from piloc.env.torchrl_env import PilocTorchRLEnv
    from piloc.maps import load_dungeon
    from piloc.sim.config import WorldConfig

    # One target each: the worlds end at different steps, so a step ends some and not others.
    native = PilocTorchRLEnv(8, world=WorldConfig(n_targets=1), maps=load_dungeon("test").grids[:8], seed=5)
    root = native.reset()
    for _ in range(250):
        native.rand_action(root)
        step = native.step(root)
        if step["next", "done"].any():
            break
        root = native.step_mdp(step)
    assert step["next", "done"].any() and not step["next", "done"].all(), "some worlds, not all, ended"
    last_grid = step["next", "agents", "observation", "grid"].clone()
    fast = native.maybe_reset(native.step_mdp(step))
    generic = EnvBase.maybe_reset(native, native.step_mdp(step))
    assert set(fast.keys(True, True)) == set(generic.keys(True, True))
    for key in generic.keys(True, True):
        assert torch.equal(fast[key], generic[key]), key
    assert not fast["done"].any()
    ended = step["next", "done"].squeeze(-1)
    assert not torch.equal(fast["agents", "observation", "grid"][ended], last_grid[ended]), "new episodes"
    assert torch.equal(step["next", "agents", "observation", "grid"], last_grid), "the step keeps its last observation"


def test_a_partial_reset_restarts_the_worlds_it_names_and_no_others():
    native, twin = native_and_twin(max_steps=50)
    root = native.reset()
    for _ in range(5):
        native.rand_action(root)
        _, root = native.step_and_maybe_reset(root)
    before = root["agents", "observation", "grid"].clone()
    ask = torch.tensor([[True], [False], [False], [True]])
    root.set("_reset", ask)
    after = native.reset(root)
    grid = after["agents", "observation", "grid"]
    assert torch.equal(grid[1:3], before[1:3]), "the worlds not named go on"
    # The named ones start the episode their seed stream gives next: the batched env, cut the same way.
    twin.reset(seed=5)
    twin.restart(torch.tensor([True, True, True, True]))
    assert torch.equal(grid[[0, 3]], twin.observation["grid"][[0, 3]])
    assert int(native.piloc_env.sim.step_count[0]) == 0 and int(native.piloc_env.sim.step_count[1]) == 5


def test_restart_refuses_a_mask_of_the_wrong_shape():
    _, twin = native_and_twin()
    twin.reset(seed=0)
    with pytest.raises(ValueError, match=r"restart mask must be bool \(4,\)"):
        twin.restart(torch.ones(3, dtype=torch.bool))


def test_torchrl_collector_gathers_consistent_steps_across_episode_ends():
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector

    native, _ = native_and_twin()
    # A policy that reads the action mask: the first move it allows.
    first_allowed = TensorDictModule(lambda mask: mask.to(torch.uint8).argmax(-1), in_keys=[("agents", "action_mask")],
                                     out_keys=[("agents", "action")])
    collector = Collector(native, first_allowed, frames_per_batch=4 * 30, total_frames=4 * 30,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (4, 30)
    grid, after = batch["agents", "observation", "grid"], batch["next", "agents", "observation", "grid"]
    done = batch["next", "done"].squeeze(-1)
    assert int(done.sum()) == 8, "every world ended two episodes (12 steps each)"
    for b in range(4):
        for t in range(29):
            # A step's "next" is the following root, unless the episode ended there: then a new one starts.
            assert torch.equal(grid[b, t + 1], after[b, t]) != bool(done[b, t]), (b, t)
    assert batch["agents", "action_mask"].gather(-1, batch["agents", "action"].unsqueeze(-1)).all()


def test_bench_clients_measures_the_three_ways_and_counts_the_steps_that_end_episodes():
    from piloc.bench.clients_bench import format_table, measure

    row = measure(8, steps=3, repeats=2, targets=1)
    assert row["batch"] == 8 and row["targets"] == 1
    for way in ("plain", "copy", "torchrl"):
        assert row[f"{way}_agent_steps_per_s"] > 0
    assert row["torchrl_over_plain"] == row["torchrl_agent_steps_per_s"] / row["plain_agent_steps_per_s"]
    ended, timed = map(int, row["steps_with_ends"].split("/"))
    assert timed == 6 and 0 <= ended <= timed
    table = format_table([row])
    assert table.splitlines()[0].startswith("| B | targets |") and "| 8 | 1 |" in table


def test_bench_clients_refuses_a_target_count_below_one():
    import argparse

    from piloc.bench.clients_bench import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(ValueError, match="--targets must be positive"):
        run(parser.parse_args(["--targets", "0"]))


def test_the_native_env_carries_the_goal_hint_when_the_env_plans_it():
    from piloc.config import load_config
    from piloc.env.build import make_env
    from piloc.env.torchrl_env import PilocTorchRLEnv

    world, maps = WorldConfig(max_steps=20), load_dungeon("test").grids[:8]
    native = PilocTorchRLEnv(4, world=world, maps=maps, seed=5, goal_hint=True)
    twin = make_env(load_config("piloc"), 4, world=world, maps=maps, goal_hint=True)
    check_env_specs(native)
    rollout = native.rollout(25, break_when_any_done=False)
    observation = twin.reset(seed=5)
    for t in range(25):
        assert torch.equal(rollout["agents", "observation", "goal_hint"][:, t], observation["goal_hint"])
        observation, *_, info = twin.step(rollout["agents", "action"][:, t])
        expected = observation["goal_hint"].clone()
        if "final" in info:
            expected[info["final"]["env_ids"]] = info["final"]["observation"]["goal_hint"]
        assert torch.equal(rollout["next", "agents", "observation", "goal_hint"][:, t], expected)
    assert rollout["next", "done"].any(), "the rollout crossed an episode end"
    assert rollout["agents", "observation", "goal_hint"].sum(-1).max() == 1, "one-hot hints"
    plain = PilocTorchRLEnv(2, world=world, maps=maps)
    assert ("agents", "observation", "goal_hint") not in plain.full_observation_spec.keys(True, True)
