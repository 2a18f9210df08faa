"""Frames of a running world, image files, and the ``piloc render-env`` command."""

import numpy as np
import pytest
from PIL import Image

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.maps import load_dungeon
from piloc.pictures import annotate, render
from piloc.sim.config import WorldConfig

SCALE = 4
# No communication, so that each agent's last_seen == t is exactly its own view.
CONFIG = WorldConfig(comm_range=0.0)


@pytest.fixture(scope="module")
def env():
    env = make_env(load_config("piloc"), 2, world=CONFIG, maps=load_dungeon("test").grids[:16], autoreset=False)
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(12):
        env.step(rng.integers(0, 4, size=(2, CONFIG.n_agents)))
    return env


def centre(image: np.ndarray, cell, panel: int = 0) -> tuple:
    """RGB at the centre pixel of ``cell`` (row, col) in panel ``panel``."""
    left = panel * (CONFIG.map_size * SCALE + render.SEPARATOR_PX)
    row, col = int(cell[0]), int(cell[1])
    return tuple(int(v) for v in image[row * SCALE + SCALE // 2, left + col * SCALE + SCALE // 2])


def test_frame_has_one_panel_per_agent_plus_the_world(env):
    image = render.frame(env, 1, scale=SCALE)
    side = CONFIG.map_size * SCALE
    u = CONFIG.n_agents
    assert image.dtype == np.uint8
    assert image.shape == (side, (1 + u) * side + u * render.SEPARATOR_PX, 3)


def test_panels_are_split_by_separator_columns(env):
    image = render.frame(env, 0, scale=SCALE)
    side = CONFIG.map_size * SCALE
    for k in range(CONFIG.n_agents):
        start = side + k * (side + render.SEPARATOR_PX)
        assert (image[:, start : start + render.SEPARATOR_PX] == render.SEPARATOR_RGB).all()


def test_agents_show_in_their_colours_in_the_world_and_their_own_panel(env):
    image = render.frame(env, 1, scale=SCALE)
    for u, cell in enumerate(env.sim.positions[1].numpy()):
        assert centre(image, cell) == render.AGENT_RGB[u]
        assert centre(image, cell, panel=1 + u) == render.AGENT_RGB[u]


def test_unfound_targets_show_in_target_red(env):
    image = render.frame(env, 0, scale=SCALE)
    unfound = [t for t in env.sim.targets[0].numpy() if not t[2]]
    assert unfound, "the fixture should leave some targets unfound"
    for row, col, _ in unfound:
        assert centre(image, (row, col)) == render.TARGET_RGB


def test_found_targets_are_not_drawn(env):
    targets = env.sim.targets
    saved = targets.clone()
    try:
        # Mark every target found and redraw: no cell may show the target red.
        targets[0, :, 2] = 1
        image = render.frame(env, 0, scale=SCALE)
    finally:
        targets.copy_(saved)
    for row, col, _ in saved[0].numpy():
        assert centre(image, (row, col)) != render.TARGET_RGB


def test_own_view_is_the_cells_the_agent_senses(env):
    sim = env.sim
    for b in range(2):
        free = sim.pool[int(sim.env_info[b, 0])].numpy() != 0
        for u, position in enumerate(sim.positions[b].numpy()):
            view = render.own_view(free, position, CONFIG.view_radius)
            assert np.array_equal(view, sim.last_seen[b, u].numpy() == int(sim.step_count[b]))


def test_unknown_cells_are_grey_in_an_agent_panel(env):
    image = render.frame(env, 0, scale=SCALE)
    unknown = np.argwhere(env.sim.known[0, 0].numpy() == 0)[0]
    assert centre(image, unknown, panel=1) == render.UNKNOWN_RGB


def test_frame_rejects_an_index_outside_the_batch(env):
    with pytest.raises(ValueError, match="index=2 is out of range; allowed is 0..1"):
        render.frame(env, 2)


def test_save_png_writes_the_image(tmp_path, env):
    image = render.frame(env, 0, scale=2)
    path = render.save_png(image, tmp_path / "sub" / "frame.png")
    assert np.array_equal(np.asarray(Image.open(path).convert("RGB")), image)


def test_save_gif_writes_every_frame(tmp_path):
    frames = [np.full((6, 8, 3), v, dtype=np.uint8) for v in (0, 100, 200)]
    path = render.save_gif(frames, tmp_path / "clip.gif", fps=10)
    with Image.open(path) as gif:
        assert gif.n_frames == 3
        assert gif.info["duration"] == 100


@pytest.fixture
def run_command(monkeypatch):
    """``piloc.cli.main``, whose command groups include ``piloc.cli.render``."""
    from piloc import cli

    assert cli.render in cli.COMMAND_GROUPS
    return cli.main


def test_render_env_command_writes_a_gif_of_the_episode(run_command, tmp_path, capsys):
    out = tmp_path / "episode.gif"
    assert run_command(["render-env", "--seed", "0", "--steps", "3", "--scale", "2", "--out", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 4  # the reset frame and one per step
    assert f"wrote {out}" in capsys.readouterr().out


def test_render_env_command_writes_the_last_frame_as_png(run_command, tmp_path, capsys):
    out = tmp_path / "last.png"
    argv = ["render-env", "--steps", "2", "--map-index", "3", "--scale", "2", "--out", str(out)]
    assert run_command(argv) == 0
    with Image.open(out) as png:
        width = 3 * 60 * 2 + 2 * render.SEPARATOR_PX
        assert png.size == (width, annotate.TITLE_PX + 60 * 2 + legend_rows(width) * annotate.LEGEND_ROW_PX + 6)
    assert f"wrote {out}" in capsys.readouterr().out


def test_render_env_command_rejects_other_file_types(run_command, tmp_path, capsys):
    assert run_command(["render-env", "--out", str(tmp_path / "episode.mp4")]) == 2
    assert "must end in .gif (the whole episode) or .png (its last frame)" in capsys.readouterr().err


# ============================================================ frames that explain themselves
def legend_rows(width: int) -> int:
    from PIL import ImageDraw, ImageFont

    draw = ImageDraw.Draw(Image.new("RGB", (width, 10)))
    return annotate.legend_layout(draw, ImageFont.load_default(size=annotate.FONT_PX), width)[1]


def test_an_annotated_frame_adds_a_title_and_a_legend_around_the_panels(env):
    panels = render.frame(env, 0, 8)
    image = annotate.annotated_frame(env, 0, 8, policy="frontier")
    height, width = panels.shape[:2]
    assert image.shape == (annotate.TITLE_PX + height + legend_rows(width) * annotate.LEGEND_ROW_PX + 6, width, 3)
    assert legend_rows(width) <= 2, "at the default scale the legend fits two rows"
    title_box = image[: annotate.TITLE_PX, :400]
    legend_box = image[annotate.TITLE_PX + height :]
    for box in (title_box, legend_box):
        assert (box != np.array(annotate.STRIP_RGB, dtype=np.uint8)).any(axis=-1).mean() > 0.02, "text is drawn"
    for _, colour in annotate.LEGEND:  # every colour has its swatch in the legend
        assert (legend_box == np.array(colour, dtype=np.uint8)).all(axis=-1).any(), colour
    assert "step 12 / " in annotate.title(env, 0, "frontier") and "policy: x" in annotate.title(env, 0, "x")
    assert "targets found" in annotate.title(env, 0, None) and "comm: range" in annotate.title(env, 0, None)


def test_map_exchanges_found_targets_and_fallback_agents_are_drawn_on_the_world(env):
    sim = env.sim
    scale, index = 8, 1
    positions = sim.positions[index].numpy()
    saved = sim.targets[index].clone()
    try:
        sim.targets[index, 0, 2] = 1  # mark target 0 found where it stands
        image = annotate.annotated_frame(env, index, scale, fallback=np.array([True, False]))
    finally:
        sim.targets[index].copy_(saved)
    world = image[annotate.TITLE_PX : annotate.TITLE_PX + 60 * scale, : 60 * scale]
    row, col = saved[0, 0].item(), saved[0, 1].item()
    assert tuple(world[row * scale, col * scale + scale // 2]) == annotate.FOUND_RGB, "found target outlined"
    r, c = positions[0]
    assert tuple(world[r * scale, c * scale + scale // 2]) == annotate.FALLBACK_RGB, "planner-driven agent ringed"
    r, c = positions[1]
    assert tuple(world[r * scale, c * scale + scale // 2]) != annotate.FALLBACK_RGB, "the other agent is not"


def test_agents_in_comm_range_are_joined_by_a_link(tmp_path):
    from piloc.sim.config import WorldConfig

    world = WorldConfig(comm_range=100.0)  # everyone in range of everyone
    linked = make_env(load_config("piloc"), 1, world=world, maps=load_dungeon("test").grids[:4], autoreset=False)
    linked.reset(seed=2)
    assert annotate.links(linked, 0) == [(0, 1)]
    image = annotate.annotated_frame(linked, 0, 8)
    world_panel = image[annotate.TITLE_PX : annotate.TITLE_PX + 60 * 8, : 60 * 8]
    assert (world_panel == np.array(annotate.LINK_RGB, dtype=np.uint8)).all(axis=-1).sum() > 8
    apart = make_env(load_config("piloc"), 1, world=CONFIG, maps=load_dungeon("test").grids[:4], autoreset=False)
    apart.reset(seed=2)
    assert annotate.links(apart, 0) == []
