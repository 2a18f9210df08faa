"""Bad input is rejected with errors that say what was expected."""

import numpy as np
import pytest
import torch

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.sim.config import WorldConfig


def room(size: int = 12) -> np.ndarray:
    grid = np.zeros((size, size), dtype=bool)
    grid[1:-1, 1:-1] = True
    return grid


@pytest.fixture(scope="module")
def env():
    environment = make_env(load_config("piloc"), 2, world=WorldConfig(map_size=12, n_targets=3), maps=room()[None])
    environment.reset(seed=0)
    return environment


def test_actions_of_the_wrong_shape_are_rejected(env):
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        env.step(torch.zeros((2, 3), dtype=torch.int64))


def test_float_actions_are_rejected(env):
    with pytest.raises(ValueError, match="integer"):
        env.step(torch.zeros((2, 2), dtype=torch.float32))


@pytest.mark.parametrize("bad", [-1, 4, 100])
def test_actions_out_of_range_are_rejected(env, bad):
    actions = torch.zeros((2, 2), dtype=torch.int64)
    actions[1, 0] = bad
    with pytest.raises(ValueError, match=r"0\.\.3"):
        env.step(actions)


def test_numpy_actions_are_accepted(env):
    env.step(np.array([[0, 1], [2, 3]]))


@pytest.mark.parametrize(
    "key,value,allowed",
    [
        ("n_agents", 0, "1 to 16"),
        ("n_agents", 17, "1 to 16"),
        ("n_targets", 0, "1 to"),
        ("map_size", 2, "4 to"),
        ("view_radius", 0.5, "1.0 to"),
        ("comm_range", -1.0, "0.0 to"),
        ("pheromone_max", 0.0, "greater than 0.0"),
        ("pheromone_decay", 1.0, "0.0 or more and less than 1.0"),
        ("max_steps", 0, "1 to"),
        ("history_length", 2, "3 to 64"),
    ],
)
def test_config_values_out_of_range_name_the_key_and_the_range(key, value, allowed):
    with pytest.raises(ValueError, match=rf"world\.{key}=.*allowed is {allowed}"):
        WorldConfig(**{key: value}).validate()


def test_nan_is_rejected():
    with pytest.raises(ValueError, match="world.view_radius=nan is out of range"):
        WorldConfig(view_radius=float("nan")).validate()


def test_even_pheromone_window_is_rejected():
    with pytest.raises(ValueError, match="world.pheromone_window=4 must be odd"):
        WorldConfig(pheromone_window=4).validate()


def test_non_integer_count_is_rejected():
    with pytest.raises(ValueError, match="world.n_agents=2.5 must be an integer"):
        WorldConfig(n_agents=2.5).validate()


def test_map_of_the_wrong_size_names_the_map():
    with pytest.raises(ValueError, match=r"map #0 is 12x12 but world.map_size=60"):
        make_env(load_config("piloc"), 1, world=WorldConfig(), maps=room()[None])


def test_map_with_too_few_free_cells_names_the_map():
    tiny = np.zeros((12, 12), dtype=bool)
    tiny[5, 3:6] = True
    with pytest.raises(ValueError, match=r"map #1 has 3 free cells, fewer than n_agents \+ n_targets = 8"):
        make_env(load_config("piloc"), 1, world=WorldConfig(map_size=12), maps=np.stack([room(), tiny]))


def test_map_without_free_cells_names_the_map():
    with pytest.raises(ValueError, match="map #0 has no free cell"):
        make_env(load_config("piloc"), 1, world=WorldConfig(map_size=12), maps=np.zeros((1, 12, 12), bool))


def test_bad_batch_size_is_rejected():
    with pytest.raises(ValueError, match="batch_size=0 must be a positive integer"):
        make_env(load_config("piloc"), 0, world=WorldConfig(map_size=12), maps=room()[None])


def test_map_ids_out_of_range_are_rejected(env):
    with pytest.raises(ValueError, match=r"map_ids must lie in 0\.\.0"):
        env.reset(seed=0, map_ids=[0, 1])


def test_step_before_reset_is_an_error():
    fresh = make_env(load_config("piloc"), 2, world=WorldConfig(map_size=12, n_targets=3), maps=room()[None])
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(torch.zeros((2, 2), dtype=torch.int64))


@pytest.mark.parametrize("bad", ["ab", None, [["x", "y"], ["z", "w"]], [[1], [2, 3]]])
def test_actions_that_are_not_numbers_get_the_documented_value_error(env, bad):
    with pytest.raises(ValueError, match=r"actions must be an integer tensor of shape \(2, 2\)"):
        env.step(bad)


def test_a_map_of_nan_is_refused_not_read_as_free():
    grid = np.full((12, 12), np.nan)
    grid[0] = 0
    with pytest.raises(ValueError, match="map #0.*values other than 0 and 1.*nan"):
        make_env(load_config("piloc"), 1, world=WorldConfig(map_size=12), maps=grid[None])


@pytest.mark.parametrize("seed", [-1, 2**64])
def test_a_seed_outside_0_to_2_64_is_refused(env, seed):
    with pytest.raises(ValueError, match=r"seed=.* is not allowed; give an int in 0\.\.2\*\*64-1"):
        env.reset(seed=seed)


@pytest.mark.parametrize("comm", ["range", "lossy"])
def test_a_negative_comm_range_other_than_minus_one_is_refused(comm):
    config = load_config("piloc", [f"comm={comm}", "comm.params.comm_range=-3"])
    with pytest.raises(ValueError, match=r"comm_range=-3.0 is not allowed; give a distance >= 0 in cells, or -1"):
        make_env(config, 1, world=WorldConfig(map_size=12, n_targets=3), maps=room()[None])
    make_env(load_config("piloc", [f"comm={comm}", "comm.params.comm_range=-1"]), 1,
             world=WorldConfig(map_size=12, n_targets=3), maps=room()[None])
