"""Specification of piloc.maps: converter, shipped archive, other sources, CLI."""

from __future__ import annotations

import io
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from piloc.cli import main as piloc_main
from piloc.maps import (
    MapError,
    MapSet,
    build_archive,
    convert_png,
    generate_rooms,
    is_connected,
    largest_component,
    load_dungeon,
    load_movingai,
    validate_grid,
)
from piloc.maps.archive import read_archive
from piloc.maps.dungeon import convert_free_pixels, pixels_to_blocks
from piloc.pictures.maps import map_to_rgb, mapset_sheet

REPO_ROOT = Path(__file__).resolve().parents[1]
SUBSET = {
    "train": ["1.png", "img_1.png", "10.png", "img_2.png", "765.png", "img_5001.png"],
    "test": ["img_6000.png", "img_10343.png", "img_8807.png", "img_11224.png"],
}


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def dungeon_dir() -> Path:
    """The dungeon PNG data set: $PILOC_DUNGEON_DIR, else the shared copy."""
    candidates = [os.environ.get("PILOC_DUNGEON_DIR"), "/work/shared/datasets/dungeon-maps",
                  REPO_ROOT / ".." / "shared" / "datasets" / "dungeon-maps"]
    for candidate in candidates:
        if candidate and (Path(candidate) / "train").is_dir() and (Path(candidate) / "test").is_dir():
            return Path(candidate)
    pytest.fail(
        "dungeon data set not found: set PILOC_DUNGEON_DIR to the folder holding train/ and test/ "
        f"PNG folders (tried {[str(c) for c in candidates if c]})"
    )


@pytest.fixture(scope="module")
def subset_dir(dungeon_dir: Path, tmp_path_factory) -> Path:
    """A small copy of the data set: a few PNGs of each split plus LICENSE."""
    root = tmp_path_factory.mktemp("dungeon-subset")
    for split, files in SUBSET.items():
        (root / split).mkdir()
        for name in files:
            shutil.copy(dungeon_dir / split / name, root / split / name)
    shutil.copy(dungeon_dir / "LICENSE", root / "LICENSE")
    return root


def shipped_grid(name: str) -> np.ndarray:
    split = name.split("/")[1]
    mapset = load_dungeon(split)
    return mapset[mapset.names.index(name)]


def write_map(path: Path, rows: list[str]) -> Path:
    header = f"type octile\nheight {len(rows)}\nwidth {len(rows[0])}\nmap\n"
    path.write_text(header + "\n".join(rows) + "\n")
    return path


# ---------------------------------------------------------------- converter


def test_convert_png_matches_shipped_grids(dungeon_dir):
    for split, files in SUBSET.items():
        for file in files:
            grid = convert_png(dungeon_dir / split / file)
            assert grid.shape == (60, 60) and grid.dtype == bool
            assert np.array_equal(grid, shipped_grid(f"dungeon/{split}/{Path(file).stem}")), file


def test_pixel_free_when_rgb_mean_above_150_ignoring_alpha(tmp_path):
    # 20x30 px: columns 0-9 have RGB mean exactly 150 (not free), 10-29 above it.
    image = np.zeros((20, 30, 4), dtype=np.uint8)
    image[:, :10, :3] = (150, 150, 150)
    image[:, 10:20, :3] = (151, 151, 151)
    image[:, 20:, :3] = (200, 200, 200)
    image[..., 3] = 0  # fully transparent: alpha must not matter
    Image.fromarray(image, "RGBA").save(tmp_path / "m.png")
    grid = convert_png(tmp_path / "m.png", size=8)
    assert grid.sum() == 2 * 2  # the 20x20 px free region -> 2x2 cells


def test_block_is_free_with_at_least_50_of_100_pixels():
    free = np.ones((10, 30), dtype=bool)
    free[:5, 10:20] = False  # middle block: exactly 50 free pixels
    free[:6, 20:30] = False  # right block: 40 free pixels
    free[0, 29] = True  # keeps the crop 30 px wide
    assert pixels_to_blocks(free).tolist() == [[True, True, False]]


def test_partial_blocks_are_padded_with_obstacle_pixels():
    # A 15x15 px crop becomes 2x2 blocks; the bottom/right blocks count
    # missing pixels as obstacles: 5x10 = 50 free (free), 5x5 = 25 (not).
    blocks = pixels_to_blocks(np.ones((15, 15), dtype=bool))
    assert blocks.tolist() == [[True, True], [True, False]]


def test_block_grid_is_centred_with_floor_offsets():
    grid, shape = convert_free_pixels(np.ones((30, 50), dtype=bool), size=10, name="synthetic")
    assert shape == (3, 5)
    rows, cols = np.nonzero(grid)
    assert (rows.min(), cols.min()) == ((10 - 3) // 2, (10 - 5) // 2)


def test_largest_component_tie_goes_to_first_free_cell_in_row_major_order():
    grid = np.array([[0, 0, 1], [1, 0, 1], [1, 0, 0]], dtype=bool)
    assert largest_component(grid).tolist() == [[False, False, True], [False, False, True], [False, False, False]]


def test_converter_keeps_only_the_largest_component():
    free = np.zeros((40, 40), dtype=bool)
    free[:10, :10] = True
    free[20:40, 20:40] = True
    grid, _ = convert_free_pixels(free, size=8, name="synthetic")
    assert grid.sum() == 4 and is_connected(grid)


def test_convert_png_that_does_not_fit_names_the_file(dungeon_dir):
    path = dungeon_dir / "train" / "img_1.png"
    with pytest.raises(MapError, match="img_1.png.*does not fit a 30x30 grid"):
        convert_png(path, size=30)


def test_convert_png_without_free_pixel_names_the_file(tmp_path):
    Image.fromarray(np.full((40, 40, 3), 127, dtype=np.uint8)).save(tmp_path / "dark.png")
    with pytest.raises(MapError, match="dark.png: no free pixel"):
        convert_png(tmp_path / "dark.png")


# ---------------------------------------------------------------- archive


def test_subset_rebuild_reproduces_shipped_entries(subset_dir):
    archive = read_archive(build_archive(subset_dir, workers=1))
    for split, files in SUBSET.items():
        names = [str(name) for name in archive[split]["names"]]
        assert sorted(names) == sorted(f"dungeon/{split}/{Path(f).stem}" for f in files)
        for name, grid in zip(names, archive[split]["grids"]):
            assert np.array_equal(grid, shipped_grid(name)), name


def test_archive_build_is_deterministic(subset_dir):
    assert build_archive(subset_dir, workers=1) == build_archive(subset_dir, workers=2)


def test_archive_zip_entries_have_fixed_time_and_load_with_np_load(subset_dir):
    data = build_archive(subset_dir, workers=1)
    infos = zipfile.ZipFile(io.BytesIO(data)).infolist()
    assert {info.date_time for info in infos} == {(1980, 1, 1, 0, 0, 0)}
    assert {info.compress_type for info in infos} == {zipfile.ZIP_DEFLATED}
    with np.load(io.BytesIO(data)) as npz:
        assert npz["train_grids"].shape == (len(SUBSET["train"]), 60 * 60 // 8)


def test_archive_sorts_maps_by_numeric_id_then_name(subset_dir):
    names = [str(n) for n in read_archive(build_archive(subset_dir, workers=1))["train"]["names"]]
    assert names == ["dungeon/train/" + s for s in ("1", "img_1", "img_2", "10", "765", "img_5001")]


def test_shipped_archive_has_5663_train_and_5218_test_maps_of_60x60():
    train, test = load_dungeon("train"), load_dungeon("test")
    assert (len(train), len(test)) == (5663, 5218)
    assert train.grids.shape[1:] == test.grids.shape[1:] == (60, 60)
    assert train.grids.dtype == bool
    assert len(set(train.names)) == 5663 and train.names[0] == "dungeon/train/1"


def test_shipped_maps_are_each_one_4_connected_component():
    for split in ("train", "test"):
        mapset = load_dungeon(split)
        assert all(is_connected(grid) for grid in mapset.grids), split


def test_shipped_free_counts_match_measured_and_spec_statistics():
    free = np.concatenate([load_dungeon(s).free_counts() for s in ("train", "test")])
    # Measured with this converter: 288 to 1,145, median 695. SPEC says 367 to
    # 1,088, median about 700; 16 of the 10,881 maps lie outside SPEC's range.
    assert (free.min(), free.max()) == (288, 1145)
    assert 680 <= np.median(free) <= 720
    assert np.mean((free >= 367) & (free <= 1088)) > 0.998


def test_shipped_maps_fit_40_rows_by_56_columns():
    grids = np.concatenate([load_dungeon(s).grids for s in ("train", "test")])
    rows, cols = grids.any(axis=2), grids.any(axis=1)
    heights = 60 - rows[:, ::-1].argmax(axis=1) - rows.argmax(axis=1)
    widths = 60 - cols[:, ::-1].argmax(axis=1) - cols.argmax(axis=1)
    assert (heights.max(), widths.max()) == (40, 56)


def test_load_dungeon_other_size_matches_fresh_conversion(dungeon_dir):
    mapset = load_dungeon("test", size=63)
    index = mapset.names.index("dungeon/test/img_8807")
    assert np.array_equal(mapset[index], convert_png(dungeon_dir / "test" / "img_8807.png", size=63))


def test_load_dungeon_unknown_split_lists_allowed_splits():
    with pytest.raises(ValueError, match="'valid'.*allowed: 'train', 'test'"):
        load_dungeon("valid")


def test_load_dungeon_is_cached_and_read_only():
    mapset = load_dungeon("train")
    assert load_dungeon("train") is mapset
    with pytest.raises(ValueError):
        mapset.grids[0, 0, 0] = True


# ---------------------------------------------------------------- MapSet and validation


def test_mapset_subset_and_free_counts():
    grids = np.zeros((3, 4, 4), dtype=bool)
    grids[1, :2, :2] = True
    grids[2, 0, :] = True
    mapset = MapSet(grids, ("a", "b", "c"), "test")
    assert mapset.size == 4 and len(mapset) == 3
    assert mapset.free_counts().tolist() == [0, 4, 4]
    sub = mapset.subset([2, 1])
    assert sub.names == ("c", "b") and np.array_equal(sub[0], grids[2])


def test_validate_grid_rejects_non_square_grid_naming_the_map():
    with pytest.raises(MapError, match="'rect'.*shape \\(4, 5\\).*square"):
        validate_grid(np.ones((4, 5), dtype=bool), "rect")


def test_validate_grid_rejects_values_other_than_0_and_1():
    with pytest.raises(MapError, match="'twos'.*only 0 and 1"):
        validate_grid(np.full((4, 4), 2), "twos")


def test_validate_grid_accepts_0_1_integers_as_bool():
    assert validate_grid(np.eye(3, dtype=np.int64), "eye").dtype == bool


def test_validate_grid_rejects_wrong_size_naming_the_map():
    with pytest.raises(MapError, match="'small'.*4x4.*needs 60x60"):
        validate_grid(np.ones((4, 4), dtype=bool), "small", size=60)


def test_validate_grid_rejects_map_without_free_cell():
    with pytest.raises(MapError, match="'walls'.*no free cell"):
        validate_grid(np.zeros((4, 4), dtype=bool), "walls", size=4)


def test_mapset_validate_names_map_with_too_few_free_cells():
    grids = np.ones((2, 4, 4), dtype=bool)
    grids[1] = False
    grids[1, 0, :3] = True
    mapset = MapSet(grids, ("roomy", "cramped"), "test")
    with pytest.raises(MapError, match="'cramped'.*3 free cells.*at least 8"):
        mapset.validate(n_agents=2, n_targets=6, size=4)


def test_shipped_maps_pass_default_validation():
    load_dungeon("train").validate(n_agents=2, n_targets=6, size=60)


def test_map_error_is_a_value_error():
    assert issubclass(MapError, ValueError)


# ---------------------------------------------------------------- MovingAI


def test_movingai_free_and_blocked_characters(tmp_path):
    mapset = load_movingai(write_map(tmp_path / "chars.map", [".GS@", "OTW."]))
    assert mapset.names == ("movingai/chars",)
    # size=None: the largest side (4); the 2 rows sit at row (4 - 2) // 2 = 1.
    assert mapset[0].astype(int).tolist() == [[0, 0, 0, 0], [1, 1, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]]


def test_movingai_smaller_map_is_centred_among_obstacles(tmp_path):
    mapset = load_movingai(write_map(tmp_path / "dot.map", ["..", ".."]), size=5)
    rows, cols = np.nonzero(mapset[0])
    assert mapset.size == 5 and (rows.min(), cols.min(), rows.max(), cols.max()) == (1, 1, 2, 2)


def test_movingai_map_larger_than_size_is_an_error(tmp_path):
    path = write_map(tmp_path / "wide.map", ["......"])
    with pytest.raises(MapError, match="wide.map.*does not fit a 4x4 grid"):
        load_movingai(path, size=4)


def test_movingai_bad_character_names_file_line_and_character(tmp_path):
    path = write_map(tmp_path / "bad.map", ["...", ".x."])
    with pytest.raises(MapError, match="bad.map line 6 column 2: character 'x'"):
        load_movingai(path)


def test_movingai_short_row_names_file_and_line(tmp_path):
    path = tmp_path / "short.map"
    path.write_text("type octile\nheight 2\nwidth 3\nmap\n...\n..\n")
    with pytest.raises(MapError, match="short.map line 6: row has 2 characters"):
        load_movingai(path)


def test_movingai_directory_loads_every_map_sorted_by_name(tmp_path):
    write_map(tmp_path / "b.map", ["...", "..."])
    write_map(tmp_path / "a.map", [".", "."])
    mapset = load_movingai(tmp_path)
    assert mapset.names == ("movingai/a", "movingai/b") and mapset.size == 3


# ---------------------------------------------------------------- procedural


@pytest.mark.parametrize("size", [8, 60, 128])
def test_rooms_maps_are_one_connected_component(size):
    mapset = generate_rooms(10, size=size, seed=5)
    assert mapset.grids.shape == (10, size, size)
    assert all(is_connected(grid) for grid in mapset.grids)


def test_rooms_same_seed_gives_same_maps():
    assert np.array_equal(generate_rooms(4, seed=7).grids, generate_rooms(4, seed=7).grids)


def test_rooms_different_seeds_give_different_maps():
    assert not np.array_equal(generate_rooms(4, seed=7).grids, generate_rooms(4, seed=8).grids)


def test_rooms_map_i_does_not_depend_on_count():
    assert np.array_equal(generate_rooms(3, seed=2).grids, generate_rooms(9, seed=2).grids[:3])


def test_rooms_names_carry_seed_and_index():
    assert generate_rooms(2, seed=4).names == ("rooms/s4/0", "rooms/s4/1")


def test_rooms_size_below_8_names_key_and_allowed_range():
    with pytest.raises(ValueError, match="size=7 .*size must be an int >= 8"):
        generate_rooms(1, size=7)


# ---------------------------------------------------------------- render


def test_map_to_rgb_scales_cells_to_pixel_squares():
    rgb = map_to_rgb(np.array([[True, False]]), scale=3)
    assert rgb.shape == (3, 6, 3) and rgb.dtype == np.uint8
    assert (rgb[:, :3] > rgb[:, 3:]).all()


def test_mapset_sheet_tiles_maps_in_columns():
    sheet = mapset_sheet(generate_rooms(5, size=10), [0, 1, 2, 3, 4], columns=2, scale=2, gutter=1)
    assert sheet.shape == (3 * 21 + 1, 2 * 21 + 1, 3)


# ---------------------------------------------------------------- command line


@pytest.mark.parametrize(
    "source",
    [["--split", "test", "--index", "3"], ["--split", "train", "--sample", "6"], ["--rooms", "1", "--sample", "4"]],
)
def test_cli_maps_show_writes_png(tmp_path, source):
    out = tmp_path / "maps.png"
    assert piloc_main(["maps", "show", *source, "--out", str(out)]) == 0
    with Image.open(out) as image:
        assert image.format == "PNG" and image.mode == "RGB"


def test_cli_maps_show_movingai_writes_png(tmp_path):
    path = write_map(tmp_path / "m.map", ["..@", "@.."])
    assert piloc_main(["maps", "show", "--movingai", str(path), "--out", str(tmp_path / "m.png")]) == 0
    assert (tmp_path / "m.png").is_file()


def test_cli_maps_build_then_check_reports_ok_on_subset(subset_dir, tmp_path, capsys):
    # The full check rebuilds all 10,881 PNGs (about a minute); the subset
    # exercises the same command path.
    out = tmp_path / "subset.npz"
    assert piloc_main(["maps", "build", "--source", str(subset_dir), "--out", str(out)]) == 0
    assert (tmp_path / "LICENSE-subset.txt").read_text().endswith((subset_dir / "LICENSE").read_text())
    assert piloc_main(["maps", "check", "--source", str(subset_dir), "--archive", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("OK:")


def test_cli_maps_check_reports_first_difference_and_exits_1(subset_dir, capsys):
    # Against the shipped archive the subset differs in map count.
    assert piloc_main(["maps", "check", "--source", str(subset_dir)]) == 1
    assert "MISMATCH" in capsys.readouterr().out


def test_shipped_licence_is_the_data_set_licence_with_attribution(dungeon_dir):
    text = (REPO_ROOT / "piloc" / "maps" / "data" / "LICENSE-dungeon-maps.txt").read_text()
    assert "DRL_robot_exploration" in text and "Robust Field Autonomy Lab" in text
    assert text.endswith((dungeon_dir / "LICENSE").read_text())


def test_cli_maps_stats_prints_count_free_cells_and_bounds(capsys):
    assert piloc_main(["maps", "stats", "--split", "test"]) == 0
    out = capsys.readouterr().out
    assert "5218 maps" in out and "min 288, median 693, max 1087" in out and "40 rows x 56 columns" in out
