"""maps.long_map_share: the free-space diameter, the weighted training pool, and where it is (not) used."""

import numpy as np
import pytest
from omegaconf import OmegaConf

from piloc.config import load_config
from piloc.env.build import load_maps, training_maps
from piloc.maps import MapSet
from piloc.maps.difficulty import emphasise_long_maps, free_space_diameters, long_map_repeats, pool_share


def grid(picture: str) -> np.ndarray:
    return np.array([[c == "." for c in line] for line in picture.strip().splitlines()])


STRAIGHT = grid("""
#######
#.....#
#######
#######
#######
#######
#######
""")
# A U-shaped corridor: its ends are 4 cells apart in the grid, 12 moves apart along it.
U_TURN = grid("""
#######
#.###.#
#.###.#
#.###.#
#.....#
#######
#######
""")
ROOM = grid("""
#######
#.....#
#.....#
#.....#
#.....#
#.....#
#######
""")
ONE_CELL = np.zeros((7, 7), dtype=bool)
ONE_CELL[3, 3] = True


def test_the_diameter_counts_moves_along_the_free_space_not_across_walls():
    diameters = free_space_diameters(np.stack([STRAIGHT, U_TURN, ROOM, ONE_CELL]))
    assert diameters.tolist() == [4, 10, 8, 0]
    assert diameters.dtype == np.int64


def test_searching_maps_in_chunks_gives_the_same_diameters():
    grids = np.stack([STRAIGHT, U_TURN, ROOM, ONE_CELL] * 3)
    assert free_space_diameters(grids, chunk=5).tolist() == free_space_diameters(grids).tolist()


def test_a_map_without_a_free_cell_is_refused_by_number():
    with pytest.raises(ValueError, match="map 1 has no free cell"):
        free_space_diameters(np.stack([ROOM, np.zeros((7, 7), dtype=bool)]))


def test_the_longest_fraction_of_maps_gets_the_share_of_the_draw():
    diameters = np.array([5, 9, 1, 7, 3, 8, 2, 6, 4, 10])
    repeats = long_map_repeats(diameters, fraction=0.2, share=0.5)
    # Maps 9 and 1 (diameters 10 and 9) are the long fifth; listed 4 times, they fill 8 of 16 entries.
    assert repeats.tolist() == [1, 4, 1, 1, 1, 1, 1, 1, 1, 4]
    assert pool_share(repeats, diameters, 0.2) == 0.5


def test_a_share_below_the_fraction_lists_the_other_maps_more_often():
    diameters = np.arange(10)
    repeats = long_map_repeats(diameters, fraction=0.5, share=0.2)
    assert repeats.tolist() == [4] * 5 + [1] * 5
    assert pool_share(repeats, diameters, 0.5) == 0.2


def test_equal_diameters_are_ranked_by_map_order():
    repeats = long_map_repeats(np.array([3, 7, 7, 7]), fraction=0.5, share=0.5)
    assert repeats.tolist() == [1, 1, 1, 1] and long_map_repeats(np.array([3, 7, 7, 7]), 0.25, 0.5).tolist() == [1, 3, 1, 1]


@pytest.mark.parametrize("fraction, share, message", [
    (0.2, 0.0, "long_map_share=0.0 must lie strictly between 0 and 1"),
    (0.2, 1.0, "long_map_share=1.0 must lie strictly between 0 and 1"),
    (0.2, -0.1, "long_map_share=-0.1"),
    (0.0, 0.5, "long_map_fraction=0.0 must lie strictly between 0 and 1"),
    (1.5, 0.5, "long_map_fraction=1.5"),
    (0.95, 0.5, "makes every one of the 10 maps a long map"),
])
def test_bad_shares_and_fractions_are_refused_with_the_allowed_range(fraction, share, message):
    with pytest.raises(ValueError, match=message):
        long_map_repeats(np.arange(10), fraction, share)


def test_the_pool_lists_every_map_with_its_name_long_maps_repeated():
    maps = MapSet(np.stack([ROOM, STRAIGHT, U_TURN, ONE_CELL]), ("room", "straight", "u", "one"), "test")
    pool, share = emphasise_long_maps(maps, fraction=0.25, share=0.5)
    # U_TURN is the long quarter: three times, so three of six entries.
    assert pool.names == ("room", "straight", "u", "u", "u", "one")
    assert share == 0.5
    assert all((pool.grids[i] == U_TURN).all() for i in (2, 3, 4))


def test_without_a_share_training_draws_the_train_split_as_it_is():
    config = load_config("piloc", ["maps.source=rooms", "maps.count=12"])
    maps, share = training_maps(config)
    assert share is None and maps.names == load_maps(config, "train").names


def test_only_the_training_env_gets_the_long_maps_more_often(tmp_path, monkeypatch):
    from piloc.cli import main
    from piloc.train import mappo

    seen = {}

    def fake_train(train_cfg, world_cfg, run_dir, resume=False, env_factory=None, experiment=None,
                   validation_env_factory=None):
        seen.update(env=env_factory(world_cfg, 4), validation=validation_env_factory(world_cfg, 4))
        return {}

    monkeypatch.setattr(mappo, "train", fake_train)
    overrides = ["maps.source=rooms", "maps.count=20", "maps.long_map_share=0.5", "maps.long_map_fraction=0.2"]
    assert main(["train", "piloc", "--run-dir", str(tmp_path), *overrides]) == 0
    config = load_config("piloc", overrides)
    split = load_maps(config, "train")
    longest = np.argsort(-free_space_diameters(split.grids), kind="stable")[:4]
    # 4 long maps of 20, each listed 4 times: 32 entries, half of them long maps.
    assert seen["env"].sim.n_maps == 32
    assert seen["validation"].sim.n_maps == 20  # validation still plays each map equally often
    train_pool, _ = training_maps(config)
    assert sorted(set(train_pool.names)) == sorted(split.names)
    assert all(train_pool.names.count(split.names[i]) == 4 for i in longest)


def test_resuming_refuses_a_changed_map_draw_and_accepts_a_config_from_before_it(tmp_path):
    from piloc.train.mappo import experiment_changes

    saved = tmp_path / "config.yaml"
    OmegaConf.save(load_config("piloc", ["maps.long_map_share=0.5"]), saved)
    assert experiment_changes(saved, load_config("piloc", ["maps.long_map_share=0.5"])) == []
    assert experiment_changes(saved, load_config("piloc", ["maps.long_map_share=0.3"])) == [
        "maps.long_map_share: 0.5 -> 0.3"]
    # A run folder written before the option has no such keys: they ran at their defaults.
    old = OmegaConf.to_container(load_config("piloc"))
    del old["maps"]["long_map_share"], old["maps"]["long_map_fraction"]
    OmegaConf.save(OmegaConf.create(old), saved)
    assert experiment_changes(saved, load_config("piloc")) == []
    assert experiment_changes(saved, load_config("piloc", ["maps.long_map_fraction=0.3"])) == [
        "maps.long_map_fraction: 0.2 -> 0.3"]
