"""``piloc render-env``: record an episode of random agents as a GIF or PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from piloc.sim.config import WorldConfig


def record_random_episode(env, steps: int, seed: int, map_index: int | None = None) -> list[np.ndarray]:
    """Frames (uint8 [H, W, 3]) of one episode with uniform random actions.

    Args:
        env: a ``PilocParallelEnv`` with ``render_mode="rgb_array"``.
        steps: most steps to play; the episode may end sooner.
        seed: seeds both the episode and the actions.
        map_index: the pool map to play (default: drawn from the seed).
    Returns:
        the frame after reset, then one per step played.
    """
    options = None if map_index is None else {"map_id": map_index}
    env.reset(seed=seed, options=options)
    # A stream of its own, so the actions do not depend on how the world draws.
    rng = np.random.default_rng([seed, 0x5EED])
    frames = [env.render()]
    for _ in range(steps):
        if not env.agents:
            break
        choices = rng.integers(0, env.action_space(env.agents[0]).n, size=len(env.agents))
        env.step(dict(zip(env.agents, choices.tolist())))
        frames.append(env.render())
    return frames


def _render_env(args: argparse.Namespace) -> int:
    from piloc.env.pettingzoo import PilocParallelEnv
    from piloc.maps import load_dungeon
    from piloc.pictures.render import check_output_options, save_gif, save_png

    out = Path(args.out)
    kind = out.suffix.lower()
    check_output_options(out, args.scale, args.fps)
    if args.steps < 0:
        raise ValueError(f"--steps {args.steps} is not allowed; give a count >= 0")
    mapset = load_dungeon(args.split)
    if args.map_index is not None and not 0 <= args.map_index < len(mapset):
        raise ValueError(
            f"--map-index {args.map_index} is out of range; the {args.split} split has maps 0 to {len(mapset) - 1}"
        )
    config = WorldConfig(n_agents=args.agents, n_targets=args.targets, map_size=mapset.size)
    env = PilocParallelEnv(config, mapset, render_mode="rgb_array", render_scale=args.scale)
    frames = record_random_episode(env, args.steps, args.seed, args.map_index)
    map_id = int(env.piloc_env.sim.env_info[0, 0])
    if kind == ".gif":
        path = save_gif(frames, out, fps=args.fps)
    else:
        path = save_png(frames[-1], out)
    height, width = frames[-1].shape[:2]
    ended = "" if len(frames) - 1 == args.steps else f" (the episode ended after {len(frames) - 1} steps)"
    what = f"{len(frames)} frames" if kind == ".gif" else "the last frame"
    print(f"wrote {path} ({what}, {width}x{height} px; map {mapset.names[map_id]}){ended}")
    return 0


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``piloc render-env`` to the top-level ``subparsers``."""
    render = subparsers.add_parser(
        "render-env", help="record an episode of random agents as a GIF (or its last frame as a PNG)",
        description=__doc__,
    )
    render.add_argument("--split", choices=("train", "test"), default="test", help="dungeon split (default: test)")
    render.add_argument("--seed", type=int, default=0, help="episode and action seed (default: 0)")
    render.add_argument("--steps", type=int, default=60, help="most steps to play (default: 60)")
    render.add_argument("--agents", type=int, default=2, help="number of agents (default: 2)")
    render.add_argument("--targets", type=int, default=6, help="number of targets (default: 6)")
    render.add_argument("--map-index", type=int, help="map of the split to play (default: drawn from the seed)")
    render.add_argument("--scale", type=int, default=8, help="pixels per cell (default: 8)")
    render.add_argument("--fps", type=float, default=8.0, help="GIF frames per second (default: 8)")
    render.add_argument("--out", default="episode.gif", metavar="PATH",
                        help="a .gif for the episode or a .png for its last frame (default: episode.gif)")
    render.set_defaults(handler=_render_env)
