"""The crowding reward term and the wall-guard planner, on their own and through piloc's config path."""

from types import SimpleNamespace

import torch

from piloc.build import make_env
from piloc.config import load_config
from piloc_extras.rewards import Crowding, CrowdingParams


def test_crowding_costs_the_penalty_once_per_close_teammate():
    # Agents 0 and 1 are one cell apart; agent 2 is far from both.
    sim = SimpleNamespace(positions=torch.tensor([[[0, 0], [0, 1], [9, 9]]], dtype=torch.int32))
    reward = Crowding(CrowdingParams(radius=1.0, penalty=0.5), sim)({})
    assert reward.dtype == torch.float32
    assert reward.tolist() == [[-0.5, -0.5, 0.0]]


def test_the_crowding_term_joins_the_reward_from_a_config():
    config = load_config("piloc", ["rewards.crowding.name=crowding", "rewards.crowding.params.radius=100"])
    env = make_env(config, batch_size=4, split="eval")
    assert "crowding" in [label for label, *_ in env.reward.terms]


def test_with_the_wall_guard_no_agent_ever_collides():
    env = make_env(load_config("piloc", ["fallback=wall-guard"]), batch_size=8, split="eval")
    env.reset(seed=0)
    generator = torch.Generator().manual_seed(0)
    for _ in range(60):
        env.step(torch.randint(0, 4, (8, 2), generator=generator))
        # Every neighbouring cell is in view, so every wall next to an agent is known.
        assert int(env.sim.quantities()["collided"].sum()) == 0
