"""Frames that explain themselves: :func:`piloc.pictures.render.frame` with a title, a legend and overlays.

:func:`annotated_frame` is what ``piloc render``, ``piloc render-env`` and
the PettingZoo ``render()`` draw. Around the panels of
:func:`~piloc.pictures.render.frame` (unchanged, so the panel pixels keep
their documented meaning) it adds:

* a **title strip** on top: the step and the step limit, targets found out
  of the total, the policy (when the caller names it) and the comm strategy;
* **overlays on the world panel**: a line between every two agents that
  exchange maps this step (``LINK_RGB``), an outline where each found
  target was found (``FOUND_RGB``), and a ring around each agent the
  fallback planner drove (``FALLBACK_RGB``);
* a **legend strip** below: a swatch and a name for every colour.

The title strip is ``TITLE_PX`` pixels high at any scale; the legend takes
as many rows of ``LEGEND_ROW_PX`` as the frame's width needs. Text is
Pillow's built-in font at ``FONT_PX``.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from piloc.pictures import render

TITLE_PX = 26
LEGEND_ROW_PX = 20
FONT_PX = 13
STRIP_RGB = (250, 250, 250)
TEXT_RGB = (20, 20, 20)
LINK_RGB = (255, 105, 0)
FOUND_RGB = (120, 0, 0)
FALLBACK_RGB = (255, 0, 140)

#: Legend entries: (name, colour), in reading order.
LEGEND = (
    ("free", render.FREE_RGB), ("obstacle", render.OBSTACLE_RGB), ("pheromone", render.PHEROMONE_RGB),
    ("target", render.TARGET_RGB), ("found here", FOUND_RGB), ("agent (its colour: view, trail)", render.AGENT_RGB[0]),
    ("map exchange", LINK_RGB), ("fallback drives", FALLBACK_RGB),
    ("unknown", render.UNKNOWN_RGB), ("known obstacle", render.KNOWN_OBSTACLE_RGB),
    ("seen now", render.FRESH_RGB), ("seen long ago", render.STALE_RGB),
)


def annotated_frame(env, index: int = 0, scale: int = 8, policy: str | None = None,
                    fallback: np.ndarray | None = None) -> np.ndarray:
    """uint8 [TITLE_PX + N * scale + legend, W, 3]: the panels of ``frame`` with the additions of the module doc.

    Args:
        env: a reset ``PilocEnv``.
        index: which environment of the batch.
        scale: pixels per cell.
        policy: the policy's name for the title; omitted when None.
        fallback: bool [U], the agents the fallback planner drove this step
            (the step's ``info["fallback"][index]``); no rings when None.
    """
    panels = render.frame(env, index, scale)
    image = Image.fromarray(panels)
    _draw_world_overlays(ImageDraw.Draw(image), env, int(index), int(scale), fallback)
    height, width = panels.shape[:2]
    font = ImageFont.load_default(size=FONT_PX)
    entries, rows = legend_layout(ImageDraw.Draw(image), font, width)
    canvas = Image.new("RGB", (width, TITLE_PX + height + rows * LEGEND_ROW_PX + 6), STRIP_RGB)
    canvas.paste(image, (0, TITLE_PX))
    draw = ImageDraw.Draw(canvas)
    draw.text((6, (TITLE_PX - FONT_PX) // 2 - 1), title(env, int(index), policy), fill=TEXT_RGB, font=font)
    top = TITLE_PX + height + 6
    for x, row, name, colour in entries:
        y = top + row * LEGEND_ROW_PX
        draw.rectangle([x, y, x + FONT_PX - 1, y + FONT_PX - 1], fill=colour, outline=TEXT_RGB)
        draw.text((x + FONT_PX + 4, y - 1), name, fill=TEXT_RGB, font=font)
    return np.asarray(canvas, dtype=np.uint8).copy()


def title(env, index: int, policy: str | None) -> str:
    """The title strip's text for environment ``index``."""
    sim = env.sim
    config = sim.config
    parts = [f"step {int(sim.step_count[index])} / {config.max_steps}",
             f"targets found {int(sim.targets_found[index])} / {config.n_targets}"]
    if policy:
        parts.append(f"policy: {policy}")
    comm = getattr(env, "plugin_names", {}).get("comm strategy")
    if comm:
        parts.append(f"comm: {comm}")
    return "    ".join(parts)


def links(env, index: int) -> list[tuple[int, int]]:
    """The agent pairs (i < j) that exchange maps this step in environment ``index``."""
    positions = env.sim.positions
    in_range = getattr(env.comm, "range_links", None)
    if in_range is not None:
        cells = positions[index].cpu().numpy().astype(np.int64)
        squared = ((cells[:, None, :] - cells[None, :, :]) ** 2).sum(axis=-1)
        linked = squared <= float(in_range) ** 2
    else:
        linked = env.comm.links(positions, env.sim.step_count)[index].cpu().numpy() != 0
    count = linked.shape[0]
    return [(i, j) for i in range(count) for j in range(i + 1, count) if linked[i, j] or linked[j, i]]


def _centre(cell, scale: int) -> tuple[float, float]:
    row, col = int(cell[0]), int(cell[1])
    return (col * scale + (scale - 1) / 2, row * scale + (scale - 1) / 2)


def _draw_world_overlays(draw: ImageDraw.ImageDraw, env, index: int, scale: int, fallback) -> None:
    sim = env.sim
    positions = sim.positions[index].cpu().numpy()
    line = max(1, scale // 4)
    for i, j in links(env, index):
        draw.line([_centre(positions[i], scale), _centre(positions[j], scale)], fill=LINK_RGB, width=line)
    for row, col, found in sim.targets[index].cpu().numpy():
        if found:
            top, left = int(row) * scale, int(col) * scale
            draw.rectangle([left, top, left + scale - 1, top + scale - 1], outline=FOUND_RGB, width=max(1, scale // 6))
    if fallback is not None:
        for u, driven in enumerate(np.asarray(fallback).reshape(-1)):
            if driven:
                top, left = int(positions[u][0]) * scale, int(positions[u][1]) * scale
                draw.rectangle([left, top, left + scale - 1, top + scale - 1], outline=FALLBACK_RGB, width=1)


def legend_layout(draw: ImageDraw.ImageDraw, font, width: int) -> tuple[list, int]:
    """``([(x, row, name, colour)], rows)``: the legend's entries placed in rows that fit ``width`` pixels."""
    entries, x, row = [], 6, 0
    for name, colour in LEGEND:
        entry_width = FONT_PX + 4 + int(draw.textlength(name, font=font))
        if x + entry_width > width - 6 and x > 6:
            x, row = 6, row + 1
        entries.append((x, row, name, colour))
        x += entry_width + 14
    return entries, row + 1
