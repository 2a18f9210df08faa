"""Every built-in comm strategy and reward term does what its docstring says."""

import numpy as np
import pytest
import torch
from piloc_plugins.comm import (
    ComponentComm,
    GlobalComm,
    NoComm,
    RangeComm,
    connected_components,
)
from piloc_plugins.rewards import (
    Collision,
    CollisionParams,
    Exploration,
    ExplorationParams,
    Pheromone,
    PheromoneParams,
    Reexploration,
    ReexplorationParams,
    TargetFound,
    TargetFoundParams,
)

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.sim import reward as fused
from piloc.sim.reference import fused_reward

# Three agents in a row: 0-1 and 1-2 are 6 cells apart, 0-2 are 12.
CHAIN = torch.tensor([[[10, 10], [10, 16], [10, 22]]], dtype=torch.int32)
STEP = torch.zeros(1, dtype=torch.int32)


def placed(positions: torch.Tensor):
    """A simulator whose agents stand on ``positions`` int32 [1, U, 2] (the range graph reads them)."""
    env = make_env(load_config("piloc", [f"world.n_agents={positions.shape[1]}"]), batch_size=1, split="eval")
    env.reset(seed=0)
    env.sim.agent_ints[..., 0:2] = positions
    return env.sim


def test_none_links_nobody():
    assert NoComm().links(CHAIN, STEP).sum() == 0


def test_range_links_only_agents_within_range_in_both_directions():
    links = RangeComm(10.0, placed(CHAIN)).links(CHAIN, STEP)[0]
    assert links.tolist() == [[0, 1, 0], [1, 0, 1], [0, 1, 0]]


def test_range_declares_the_range_graph_so_the_kernel_builds_it():
    assert RangeComm(7.5, placed(CHAIN)).range_links == 7.5
    assert ComponentComm(7.5, placed(CHAIN)).range_links is None


def test_component_links_every_pair_of_a_connected_group():
    links = ComponentComm(10.0, placed(CHAIN)).links(CHAIN, STEP)[0]
    assert links.tolist() == [[0, 1, 1], [1, 0, 1], [1, 1, 0]]


def test_component_keeps_separate_groups_apart():
    apart = torch.tensor([[[0, 0], [0, 5], [40, 40], [40, 45]]], dtype=torch.int32)
    links = ComponentComm(10.0, placed(apart)).links(apart, STEP)[0]
    assert links.tolist() == [[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]]


def test_connected_components_of_a_long_chain():
    u = 9
    adjacency = torch.zeros((1, u, u), dtype=torch.bool)
    for i in range(u - 1):
        adjacency[0, i, i + 1] = adjacency[0, i + 1, i] = True
    closure = connected_components(adjacency)[0]
    assert closure.sum() == u * (u - 1)


def test_global_links_everyone_at_any_distance():
    links = GlobalComm().links(CHAIN, STEP)[0]
    assert links.tolist() == [[0, 1, 1], [1, 0, 1], [1, 1, 0]]


def lossy_env(drop: float, seed: int = 0):
    config = load_config("piloc", ["comm=lossy", f"comm.params.drop_probability={drop}",
                                   f"comm.params.seed={seed}", "world.comm_range=100", "world.n_agents=4"])
    env = make_env(config, batch_size=64, split="eval")
    env.reset(seed=3)
    return env


def test_lossy_drops_links_at_the_configured_rate_symmetrically():
    env = lossy_env(0.3)
    kept = []
    for t in range(10):
        env.sim.env_info[:, 3] = t
        links = env.comm.links(env.sim.positions, env.sim.step_count)
        assert torch.equal(links, links.transpose(1, 2))
        kept.append(links.sum().item() / (64 * 12))
    assert abs(np.mean(kept) - 0.7) < 0.03


def test_lossy_is_reproducible_and_its_seed_changes_the_pattern():
    first = lossy_env(0.5, seed=0)
    again = lossy_env(0.5, seed=0)
    other = lossy_env(0.5, seed=1)
    pattern = lambda env: env.comm.links(env.sim.positions, env.sim.step_count)  # noqa: E731
    assert torch.equal(pattern(first), pattern(again))
    assert not torch.equal(pattern(first), pattern(other))


@pytest.mark.parametrize("drop,expected_fraction", [(0.0, 1.0), (1.0, 0.0)])
def test_lossy_extremes_keep_all_or_no_links(drop, expected_fraction):
    env = lossy_env(drop)
    links = env.comm.links(env.sim.positions, env.sim.step_count)
    assert links.sum().item() == expected_fraction * 64 * 12


def test_lossy_rejects_a_probability_outside_0_to_1():
    with pytest.raises(ValueError, match=r"drop_probability=1.5 must lie in 0..1"):
        lossy_env(1.5)


def test_global_comm_gives_every_agent_the_union_of_maps():
    env = make_env(load_config("piloc", ["comm=global", "world.n_agents=3"]), batch_size=4, split="eval")
    env.reset(seed=0)
    for _ in range(15):
        env.step(torch.randint(0, 4, (4, 3)))
    known = env.sim.known
    assert torch.equal(known[:, 0], known[:, 1]) and torch.equal(known[:, 1], known[:, 2])


def test_no_comm_keeps_maps_apart():
    env = make_env(load_config("piloc-com", ["world.n_agents=2"]), batch_size=4, split="eval")
    env.reset(seed=0)
    for _ in range(15):
        env.step(torch.randint(0, 4, (4, 2)))
    assert not torch.equal(env.sim.known[:, 0], env.sim.known[:, 1])


def test_messages_and_bytes_count_links_at_a_full_map_each():
    env = make_env(load_config("piloc", ["comm=global", "world.n_agents=3"]), batch_size=2, split="eval")
    env.reset(seed=0)
    _, _, _, _, info = env.step(torch.zeros((2, 3), dtype=torch.int64))
    assert info["messages"].tolist() == [6.0, 6.0]
    assert info["bytes"].tolist() == [6.0 * 5 * 60 * 60] * 2


QUANTITIES = {
    "newly_revealed": torch.tensor([[3, 0]], dtype=torch.int32),
    "found_by_agent": torch.tensor([[0, 2]], dtype=torch.int32),
    "reexplore_sum": torch.tensor([[150.0, 80.0]]),
    "collided": torch.tensor([[1, 0]], dtype=torch.int32),
    "pheromone_sum": torch.tensor([[2.0, 0.0]]),
    "pheromone_sum_before": torch.tensor([[4.0, 0.0]]),
}


def engine_value(term) -> torch.Tensor:
    """A fused term's value on QUANTITIES, with weight 1, by the engine's formula (the numpy reference's)."""
    assert term.fused is not None, "built-in terms are computed by the engine"
    return torch.from_numpy(fused_reward(QUANTITIES, fused.pack([("term", 1.0, term.fused)])))


def test_exploration_pays_half_per_revealed_cell():
    assert engine_value(Exploration(ExplorationParams())).tolist() == [[1.5, 0.0]]


def test_reexploration_pays_the_view_sum_or_the_found_value():
    value = engine_value(Reexploration(ReexplorationParams()))
    assert torch.allclose(value, torch.tensor([[0.01 * 150 - 1, 0.1]]))


def test_collision_costs_three():
    assert engine_value(Collision(CollisionParams())).tolist() == [[-3.0, 0.0]]


def test_pheromone_rewards_less_pheromone_and_guards_a_zero_window():
    value = engine_value(Pheromone(PheromoneParams()))
    assert torch.allclose(value, torch.tensor([[0.1 * (4 - 2) / 4 + 0.1 * (4 - 2), 0.0]]))


def test_target_found_is_zero_by_default_and_pays_its_bonus():
    assert engine_value(TargetFound(TargetFoundParams())).tolist() == [[0.0, 0.0]]
    assert engine_value(TargetFound(TargetFoundParams(bonus=2.0))).tolist() == [[0.0, 4.0]]


def test_the_paper_reward_config_is_computed_by_the_kernel_as_specs_reward():
    env = make_env(load_config("piloc"), batch_size=4, split="eval")
    assert env.sim.computes_reward and not env.reward.torch_terms
    env.reset(seed=1)
    for _ in range(30):
        _, reward, terminated, truncated, _ = env.step(torch.randint(0, 4, (4, 2)))
        running = ~(terminated | truncated)
        spec = fused_reward({k: v.numpy() for k, v in env.sim.quantities().items()}, fused.PAPER)
        assert torch.allclose(reward[running], torch.from_numpy(spec)[running], atol=1e-6)


def test_weights_scale_the_fused_terms():
    plain = make_env(load_config("piloc"), batch_size=2, split="eval")
    doubled = make_env(load_config("piloc", ["rewards.exploration.weight=2.0", "rewards.collision.weight=0.0"]),
                       batch_size=2, split="eval")
    plain.reset(seed=4)
    doubled.reset(seed=4)
    for _ in range(10):
        actions = torch.randint(0, 4, (2, 2))
        _, reward_plain, *_ = plain.step(actions)
        _, reward_doubled, *_ = doubled.step(actions)
        q = plain.sim.quantities()
        expected = reward_plain + 0.5 * q["newly_revealed"].float() + 3.0 * q["collided"].float()
        assert torch.allclose(reward_doubled, expected, atol=1e-5)


def test_one_fused_kind_listed_twice_is_a_config_error():
    from omegaconf import OmegaConf

    from piloc.config import ConfigError

    config = load_config("piloc")
    config.rewards["again"] = OmegaConf.merge(config.rewards["exploration"], {"weight": 0.5})
    with pytest.raises(ConfigError, match=r"'exploration' and 'again' are both 'exploration'"):
        make_env(config, batch_size=1, split="eval")


def test_the_pheromone_ablation_hides_the_window_and_the_field():
    env = make_env(load_config("piloc-ph"), batch_size=2, split="eval")
    obs = env.reset(seed=0)
    for _ in range(10):
        obs, _, _, _, _ = env.step(torch.randint(0, 4, (2, 2)))
    assert "pheromone" not in obs
    assert obs["state"][:, 3].sum() == 0
    assert env.sim.pheromone.sum() > 0  # still simulated, just not shown


def test_the_hybrid_fallback_takes_over_stuck_agents_only():
    from piloc_plugins.fallback import HybridPlanner

    env = make_env(load_config("piloc", ["fallback=hybrid"]), batch_size=8, split="eval")
    assert isinstance(env.planner, HybridPlanner)
    env.reset(seed=2)
    took_over = torch.zeros((8, 2), dtype=torch.bool)
    for t in range(40):
        # Left, right, left, right...: the agent paces between two cells and gets stuck.
        actions = torch.full((8, 2), 0 if t % 2 == 0 else 2, dtype=torch.int64)
        _, _, _, _, info = env.step(actions)
        if t < 3:
            # Before this step's override the agent has stood on t + 1 cells: fewer than 4 occurrences.
            assert not info["fallback"].any(), "nobody can be stuck before standing on a cell 4 times"
        took_over |= info["fallback"]
    assert took_over.any()


def test_no_fallback_means_no_planner():
    env = make_env(load_config("piloc", ["fallback=none"]), batch_size=2, split="eval")
    env.reset(seed=0)
    _, _, _, _, info = env.step(torch.zeros((2, 2), dtype=torch.int64))
    assert env.planner is None and "fallback" not in info


def test_the_hybrid_fallback_rejects_an_unknown_end_rule():
    with pytest.raises(ValueError, match="goal_done='never'; allowed: seen, explored"):
        make_env(load_config("piloc", ["fallback=hybrid", "fallback.params.goal_done=never"]), batch_size=1, split="eval")
