"""The gossip plugin, installed as its own distribution, works through piloc's config path."""

import torch

from piloc.config import load_config
from piloc.contract.manager import describe_plugins, registry
from piloc.env.build import make_env


def test_gossip_is_found_through_its_entry_point():
    provided = registry("comm")["gossip"]
    assert provided.plugin == "gossip"
    record = next(r for r in describe_plugins() if r["plugin"] == "gossip")
    assert record["distribution"] == "piloc-gossip"
    assert record["hooks"] == ["piloc_comm_strategies"]


def test_each_agent_pushes_to_at_most_one_peer_in_range():
    config = load_config("piloc", ["comm=gossip", "world.n_agents=4", "world.comm_range=60"])
    env = make_env(config, batch_size=8, split="eval")
    env.reset(seed=0)
    for _ in range(20):
        env.step(torch.randint(0, 4, (8, 4)))
        links = env.comm.links(env.sim.positions, env.sim.step_count)
        assert links.sum(dim=1).max() <= 1  # one receiver per sender column
        assert (links.sum(dim=1) == 1).all()  # with unlimited range every sender reaches someone


def test_gossip_sends_fewer_messages_than_range_and_is_reproducible():
    def messages(name: str, seed: int) -> float:
        config = load_config("piloc", [f"comm={name}", "world.n_agents=4", "world.comm_range=30"])
        env = make_env(config, batch_size=8, split="eval")
        env.reset(seed=seed)
        generator = torch.Generator().manual_seed(0)
        total = 0.0
        for _ in range(40):
            _, _, _, _, info = env.step(torch.randint(0, 4, (8, 4), generator=generator))
            total += float(info["messages"].sum())
        return total

    assert messages("gossip", 1) < messages("range", 1)
    assert messages("gossip", 1) == messages("gossip", 1)
