"""Pictures of a running PILOC world: RGB frames, PNG and GIF files.

:func:`frame` draws one environment of a :class:`piloc.env.PilocEnv` as
``1 + U`` square panels of ``N * scale`` pixels, side by side, separated by
``SEPARATOR_PX`` columns of ``SEPARATOR_RGB``:

* **World panel** (left), the truth: free cells ``FREE_RGB``, obstacles
  ``OBSTACLE_RGB``; the pheromone field blended towards ``PHEROMONE_RGB``
  with weight ``PHEROMONE_ALPHA_MAX * sqrt(P / P_max)`` (the square root
  keeps the faint trails that dominate the field visible); each agent's
  current view (what its own sensing covers this step, :func:`own_view`)
  blended towards the agent's colour with weight ``VIEW_ALPHA``; unfound targets as ``TARGET_RGB``
  squares inset ``scale // 4`` pixels (found targets are not drawn); agents
  as squares of ``AGENT_RGB[u]`` inset ``scale // 8`` pixels.
* **Agent panels**, one per agent ``u``, what it knows (its observation
  grid): unknown ``UNKNOWN_RGB``, obstacle ``KNOWN_OBSTACLE_RGB``, free
  cells from ``FRESH_RGB`` (seen this step, mark 0) to ``STALE_RGB``
  (mark at its maximum), linear in the time mark; its own trail blended
  towards its colour (``TRAIL_ALPHAS`` for the two previous cells) and its
  current cell an ``AGENT_RGB[u]`` square like in the world panel.

The centre pixel of a cell always shows the top layer exactly: an agent's
cell centre is ``AGENT_RGB[u]`` and an unfound target's is ``TARGET_RGB``.
Pure numpy; files are written with Pillow.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from piloc.sim.los import sight_table

FREE_RGB = (236, 236, 236)
OBSTACLE_RGB = (48, 48, 48)
PHEROMONE_RGB = (255, 190, 0)
PHEROMONE_ALPHA_MAX = 0.85
VIEW_ALPHA = 0.3
TARGET_RGB = (220, 20, 20)
UNKNOWN_RGB = (150, 150, 150)
KNOWN_OBSTACLE_RGB = (0, 0, 0)
FRESH_RGB = (255, 255, 255)
STALE_RGB = (170, 195, 235)
TRAIL_ALPHAS = (0.6, 0.3)
SEPARATOR_RGB = (90, 60, 120)
SEPARATOR_PX = 2
# Sixteen (MAX_AGENTS) colours far from the target red and the pheromone amber.
AGENT_RGB = (
    (31, 119, 180), (44, 160, 44), (148, 103, 189), (23, 190, 207),
    (227, 119, 194), (140, 86, 75), (0, 0, 139), (0, 128, 128),
    (128, 128, 0), (255, 0, 255), (0, 100, 0), (100, 149, 237),
    (75, 0, 130), (160, 82, 45), (0, 255, 127), (112, 128, 144),
)

# Observation codes (piloc.env): obstacle-map channel, exploration channel, trail.
_CODE_UNKNOWN, _CODE_OBSTACLE = 127, 255
_CODE_UNEXPLORED, _MARK_LEVELS = 255, 250
_TRAIL_PREVIOUS = (170, 85)


def agent_colour(u: int) -> tuple[int, int, int]:
    """RGB of agent ``u`` (the palette repeats after 16 agents)."""
    return AGENT_RGB[u % len(AGENT_RGB)]


def frame(env, index: int = 0, scale: int = 8) -> np.ndarray:
    """uint8 [N * scale, (1 + U) * N * scale + U * SEPARATOR_PX, 3] picture of environment ``index``.

    Args:
        env: a ``PilocEnv`` that has been reset (reads ``env.sim``).
        index: which environment of the batch, 0..B-1.
        scale: pixels per cell, an int >= 1.
    Colours and layout: see the module docstring.
    """
    sim = getattr(env, "sim", None)
    if sim is None:
        raise ValueError(f"frame() needs a piloc.env.PilocEnv, got {type(env).__name__}")
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < sim.batch_size:
        raise ValueError(f"index={index!r} is out of range; allowed is 0..{sim.batch_size - 1}")
    if isinstance(scale, bool) or not isinstance(scale, (int, np.integer)) or scale < 1:
        raise ValueError(f"scale={scale!r} is not allowed; give an int >= 1 (pixels per cell)")
    index, scale = int(index), int(scale)
    panels = [_upscale(_world_cells(sim, index), scale)]
    _draw_targets(panels[0], sim, index, scale)
    _draw_agents(panels[0], sim.positions[index].cpu().numpy(), scale)
    grid = sim.grid[index].cpu().numpy()
    for u in range(grid.shape[0]):
        panel = _upscale(_knowledge_cells(grid[u], u), scale)
        here = np.argwhere(grid[u, 2] == 255)
        _draw_agents(panel, here, scale, first=u)
        panels.append(panel)
    separator = np.empty((panels[0].shape[0], SEPARATOR_PX, 3), dtype=np.uint8)
    separator[:] = SEPARATOR_RGB
    pieces = [panels[0]]
    for panel in panels[1:]:
        pieces += [separator, panel]
    return np.concatenate(pieces, axis=1)


def _blend(rgb: np.ndarray, colour, alpha) -> np.ndarray:
    """float [..., 3] ``rgb`` moved towards ``colour`` by ``alpha`` (scalar or [...])."""
    alpha = np.asarray(alpha, dtype=np.float64)[..., None]
    return rgb + alpha * (np.asarray(colour, dtype=np.float64) - rgb)


def _to_bytes(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _world_cells(sim, index: int) -> np.ndarray:
    """uint8 [N, N, 3] world panel at one pixel per cell."""
    map_id = int(sim.env_info[index, 0])
    free = sim.pool[map_id].cpu().numpy() != 0
    rgb = np.where(free[..., None], np.float64(FREE_RGB), np.float64(OBSTACLE_RGB))
    pheromone = sim.pheromone[index].cpu().numpy().astype(np.float64)
    level = np.clip(pheromone / sim.config.pheromone_max, 0.0, 1.0)
    rgb = _blend(rgb, PHEROMONE_RGB, PHEROMONE_ALPHA_MAX * np.sqrt(level))
    for u, position in enumerate(sim.positions[index].cpu().numpy()):
        view = own_view(free, position, sim.config.view_radius)
        rgb = _blend(rgb, agent_colour(u), VIEW_ALPHA * view)
    return _to_bytes(rgb)


def own_view(free: np.ndarray, position, radius: float) -> np.ndarray:
    """bool [N, N]: the cells an agent at ``position`` (row, col) sees on map ``free`` bool [N, N].

    The sensing rule of ``piloc.sim.reference`` (same sight table). The
    simulator's ``last_seen == t`` is not this: after a map exchange it also
    holds the cells that linked agents saw this step.
    """
    table = sight_table(float(radius))
    n = free.shape[0]
    row, col = int(position[0]), int(position[1])
    padded = np.zeros((n + 2, n + 2), dtype=bool)  # off-grid cells are obstacles
    padded[1:-1, 1:-1] = free
    cells = np.array([row, col]) + table.offsets  # [K, 2]
    on_grid = ((cells >= 0) & (cells < n)).all(axis=1)
    ray_cells = np.clip(np.array([row, col]) + table.rays, -1, n) + 1  # [K, L, 2], padded coords
    used = np.arange(table.rays.shape[1])[None, :] < table.ray_lengths[:, None]
    clear = (padded[ray_cells[..., 0], ray_cells[..., 1]] | ~used).all(axis=1)
    view = np.zeros((n, n), dtype=bool)
    seen = cells[on_grid & clear]
    view[seen[:, 0], seen[:, 1]] = True
    return view


def _knowledge_cells(grid: np.ndarray, u: int) -> np.ndarray:
    """uint8 [N, N, 3] agent panel at one pixel per cell from its grid uint8 [3, N, N]."""
    occupancy, marks, trail = grid
    staleness = np.where(marks == _CODE_UNEXPLORED, 0, marks).astype(np.float64) / _MARK_LEVELS
    rgb = _blend(np.broadcast_to(np.float64(FRESH_RGB), occupancy.shape + (3,)), STALE_RGB, staleness)
    rgb = np.where((occupancy == _CODE_UNKNOWN)[..., None], np.float64(UNKNOWN_RGB), rgb)
    rgb = np.where((occupancy == _CODE_OBSTACLE)[..., None], np.float64(KNOWN_OBSTACLE_RGB), rgb)
    for code, alpha in zip(_TRAIL_PREVIOUS, TRAIL_ALPHAS):
        rgb = _blend(rgb, agent_colour(u), alpha * (trail == code))
    return _to_bytes(rgb)


def _upscale(cells: np.ndarray, scale: int) -> np.ndarray:
    return np.repeat(np.repeat(cells, scale, axis=0), scale, axis=1)


def _fill_cell(image: np.ndarray, row: int, col: int, scale: int, inset: int, colour) -> None:
    # Keep at least the centre pixel whatever the inset, so small scales still show it.
    inset = min(inset, (scale - 1) // 2)
    top, left = row * scale + inset, col * scale + inset
    image[top : (row + 1) * scale - inset, left : (col + 1) * scale - inset] = colour


def _draw_targets(image: np.ndarray, sim, index: int, scale: int) -> None:
    for row, col, found in sim.targets[index].cpu().numpy():
        if not found:
            _fill_cell(image, int(row), int(col), scale, scale // 4, TARGET_RGB)


def _draw_agents(image: np.ndarray, positions: np.ndarray, scale: int, first: int | None = None) -> None:
    """Agents at ``positions`` int [K, 2]; colour of agent k, or of ``first`` for every one."""
    for k, (row, col) in enumerate(positions):
        _fill_cell(image, int(row), int(col), scale, scale // 8, agent_colour(k if first is None else first))


def check_output_options(out: Path, scale: int, fps: float) -> None:
    """Reject a render command's bad ``--out``, ``--scale`` or ``--fps`` with a message saying what is allowed."""
    if out.suffix.lower() not in (".gif", ".png"):
        raise ValueError(f"--out {out} must end in .gif (the whole episode) or .png (its last frame)")
    if scale < 1:
        raise ValueError(f"--scale {scale} is not allowed; give pixels per cell >= 1")
    if fps <= 0:
        raise ValueError(f"--fps {fps} is not allowed; give a positive rate")


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write uint8 [H, W, 3] ``image`` to ``path`` as PNG (making parent folders); returns the path."""
    image = _check_image(image, "save_png")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="PNG")
    return path


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 8.0) -> Path:
    """Write uint8 [H, W, 3] ``frames`` (all one size) as a looping GIF at ``fps``; returns the path.

    GIF stores delays in hundredths of a second, so the rate is rounded to that.
    """
    frames = [_check_image(f, "save_gif") for f in frames]
    if not frames:
        raise ValueError("save_gif needs at least one frame, got none")
    if any(f.shape != frames[0].shape for f in frames):
        raise ValueError(f"save_gif needs frames of one size; the first is {frames[0].shape}, "
                         f"others are {sorted({f.shape for f in frames} - {frames[0].shape})}")
    if not fps > 0:
        raise ValueError(f"fps={fps!r} is not allowed; give a positive number of frames per second")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    duration_ms = max(10, int(round(100.0 / fps)) * 10)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
    return path


def _check_image(image: np.ndarray, who: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{who} needs [H, W, 3] uint8 images, got shape {image.shape} dtype {image.dtype}")
    return image
