"""``piloc train``: run or resume MAPPO training.

    piloc train [--run-dir DIR] [--resume] [key=value ...]

``key=value`` are OmegaConf dotlist overrides of ``train.*`` (TrainConfig)
and ``world.*`` (WorldConfig), e.g. ``train.num_envs=64 world.n_agents=3``.
Resuming reads the run's ``config.yaml`` first, so ``--resume`` alone
continues the same run; overrides may then only extend it (see
``piloc.train.mappo.RESUMABLE_CHANGES``).
"""

from __future__ import annotations

import argparse
import difflib
import sys
import time
from pathlib import Path

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from piloc.sim.config import WorldConfig
from piloc.train.config import TrainConfig


def load_run_config(overrides, base_yaml: str | Path | None = None) -> tuple[TrainConfig, WorldConfig]:
    """``(train_cfg, world_cfg)`` from defaults, an optional saved ``config.yaml`` and dotlist overrides.

    Raises ValueError naming an unknown key (with the closest valid one) or a bad value.
    """
    schema = OmegaConf.create({"train": OmegaConf.structured(TrainConfig), "world": OmegaConf.structured(WorldConfig)})
    layers = []
    if base_yaml is not None:
        layers.append(OmegaConf.load(base_yaml))
    overrides = list(overrides)
    for item in overrides:
        key = item.split("=", 1)[0]
        if "=" not in item or not (key.startswith("train.") or key.startswith("world.")):
            raise ValueError(f"override {item!r} must look like train.KEY=VALUE or world.KEY=VALUE")
    if overrides:
        layers.append(OmegaConf.from_dotlist(overrides))
    config = schema
    for layer in layers:
        try:
            config = OmegaConf.merge(config, layer)
        except OmegaConfBaseException as error:
            key = str(getattr(error, "full_key", "") or "")
            known = _keys(schema)
            close = difflib.get_close_matches(key, known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"bad config key or value {key!r}: {str(error).splitlines()[0]}{hint}") from error
    train_cfg = OmegaConf.to_object(config.train).validate()
    world_cfg = OmegaConf.to_object(config.world).validate()
    return train_cfg, world_cfg


def _keys(node, prefix: str = "") -> list[str]:
    keys = []
    for key, value in node.items():
        name = f"{prefix}{key}"
        keys += _keys(value, f"{name}.") if OmegaConf.is_config(value) and hasattr(value, "items") else [name]
    return keys


def _run(args: argparse.Namespace) -> int:
    from piloc.train.mappo import CONFIG_NAME, TrainingDiverged, train

    run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}")
    base = run_dir / CONFIG_NAME if args.resume and (run_dir / CONFIG_NAME).exists() else None
    train_cfg, world_cfg = load_run_config(args.overrides, base)
    print(f"run folder: {run_dir}", file=sys.stderr)
    try:
        row = train(train_cfg, world_cfg, run_dir, resume=args.resume)
    except TrainingDiverged as error:
        print(f"piloc train: {error}", file=sys.stderr)
        return 1
    except FileExistsError as error:
        raise ValueError(str(error)) from error
    if row:
        print(f"done: update {row['update']}, {row['agent_steps']} agent-steps, "
              f"mean return {row['episode_return']:.2f}, curriculum limit {row['curriculum_limit']}", file=sys.stderr)
    return 0


def add_commands(subparsers) -> None:
    parser = subparsers.add_parser("train", help="train the shared actor-critic with MAPPO",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", help="run folder (default runs/<date-time>)")
    parser.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoint")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="train.* / world.* overrides")
    parser.set_defaults(handler=_run)
