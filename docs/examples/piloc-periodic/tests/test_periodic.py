"""The periodic comm plugin, installed as its own distribution, through piloc's config path."""

import pytest
import torch

from piloc.build import make_env
from piloc.config import load_config
from piloc.plugin_manager import registry


def messages_per_step(overrides: list[str], steps: int = 12) -> list[float]:
    env = make_env(load_config("piloc", overrides), batch_size=4, split="eval")
    env.reset(seed=0)
    generator = torch.Generator().manual_seed(0)
    per_step = []
    for _ in range(steps):
        _, _, _, _, info = env.step(torch.randint(0, 4, (4, 2), generator=generator))
        per_step.append(float(info["messages"].sum()))
    return per_step


def test_periodic_is_found_through_its_entry_point():
    assert registry("comm")["periodic"].plugin == "periodic"


def test_agents_exchange_maps_only_on_every_period_th_step():
    # A range larger than the map: every pair is in range, so only the period decides.
    per_step = messages_per_step(["comm=periodic", "comm.params.period=3", "world.comm_range=100"])
    assert per_step == [8.0 if step % 3 == 0 else 0.0 for step in range(1, 13)]


def test_period_one_sends_what_range_sends():
    assert messages_per_step(["comm=periodic", "comm.params.period=1"]) == messages_per_step(["comm=range"])


def test_a_period_below_one_is_a_config_error_naming_the_plugin():
    with pytest.raises(ValueError, match="periodic.*period=0 must be at least 1"):
        make_env(load_config("piloc", ["comm=periodic", "comm.params.period=0"]), batch_size=1, split="eval")
