"""The Taichi kernels against the numpy reference, on the real dungeon maps."""

import pytest
import torch

from piloc.config import load_config
from piloc.env import seeds_for
from piloc.env.build import make_env
from piloc.maps import load_dungeon
from piloc.maps.procedural import generate_rooms
from piloc.sim.config import WorldConfig
from piloc.sim.reference import ReferenceWorld
from piloc.sim.reference_check import CASES, assert_same_observation, roll_both

STEPS = 220


@pytest.mark.parametrize("agents,radius,comm,batch", CASES)
def test_kernels_match_reference_for_200_steps(agents, radius, comm, batch):
    maps = load_dungeon("test").subset(range(40))
    config = WorldConfig(n_agents=agents, n_targets=6, view_radius=radius, comm_range=comm, max_steps=60)
    episodes_ended, _ = roll_both(config, maps.grids, batch, seed=1000 + agents, steps=STEPS)
    assert episodes_ended >= batch * 3, "the rollout should cross several auto-resets"


def test_kernels_match_reference_past_saturated_marks():
    # Episodes longer than 250 steps: marks saturate at code 250 while the
    # last-seen steps keep their exact values (the kernels age marks in place).
    maps = load_dungeon("test").subset(range(40))
    config = WorldConfig(n_agents=2, n_targets=40, comm_range=3.0, max_steps=270)
    _, longest = roll_both(config, maps.grids, batch=2, seed=5, steps=275)
    assert longest > 255, "an episode should run past the age at which marks saturate"


def test_kernels_match_reference_with_a_general_mark_table():
    # A rate whose codes are not plain ages: the kernels rebuild every mark from last_seen.
    maps = load_dungeon("test").subset(range(40))
    config = WorldConfig(n_agents=2, n_targets=6, time_mark_rate=0.3 / 97, max_steps=120)
    roll_both(config, maps.grids, batch=2, seed=6, steps=130)


def test_kernels_match_reference_when_planes_do_not_split_into_words():
    # 13 x 13 = 169 cells per plane, not a multiple of 8: marks age cell by cell.
    maps = generate_rooms(6, size=13, seed=3)
    config = WorldConfig(map_size=13, n_agents=2, n_targets=3, view_radius=3.0, comm_range=5.0, max_steps=40)
    episodes_ended, _ = roll_both(config, maps.grids, batch=3, seed=7, steps=120)
    assert episodes_ended >= 3


def test_kernels_match_reference_when_every_agent_always_hears_every_other():
    # Agents always in range: after each exchange all maps are the same, and the
    # next exchange visits only the cells around the agents (kernels.ENV_SYNCED).
    from piloc.sim import kernels

    maps = load_dungeon("test").subset(range(40))
    config = WorldConfig(n_agents=3, n_targets=6, comm_range=200.0, max_steps=60)
    checked = []

    def all_maps_the_same(env):
        sim = env.sim
        assert sim.env_info[:, kernels.ENV_SYNCED].tolist() == [1, 1, 1]
        for agent in range(1, config.n_agents):
            assert torch.equal(sim.known[:, agent], sim.known[:, 0])
            assert torch.equal(sim.last_seen[:, agent], sim.last_seen[:, 0])
        checked.append(True)

    episodes_ended, _ = roll_both(config, maps.grids, batch=3, seed=11, steps=130, on_step=all_maps_the_same)
    assert len(checked) == 130 and episodes_ended >= 3


def test_reference_explicit_map_ids_match():
    maps = load_dungeon("test").subset(range(10))
    config = WorldConfig()
    env = make_env(load_config("piloc"), 2, world=config, maps=maps)
    ref = ReferenceWorld(config, maps.grids)
    obs = env.reset(seed=7, map_ids=[3, 9])
    ref_obs = ref.reset([s & 0xFFFFFFFF for s in seeds_for(7, 2).tolist()], map_ids=[3, 9])
    assert env.sim.env_info[:, 0].tolist() == [3, 9]
    assert_same_observation(obs, ref_obs, "after reset with map ids")
