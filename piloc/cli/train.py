"""``piloc train``: run or resume training (MAPPO; ``algo=qmix`` or ``algo=masac`` for the off-policy baselines).

    piloc train [EXPERIMENT] [--run-dir DIR] [--resume] [override ...]

EXPERIMENT is an experiment name under ``configs/experiment`` (default
``piloc``) or a YAML path; overrides are the project's usual ``group=choice``
and ``dotted.key=value`` (``train.num_envs=64 world.n_agents=3
comm=component``). The environment is built by ``piloc.env.build.make_env``, so
the experiment's comm strategy and reward terms are the ones trained with.
Resuming reads the run's ``config.yaml`` (the whole resolved experiment), so
``--resume`` alone continues the same run; overrides may then only extend it
(see ``piloc.train.mappo.RESUMABLE_CHANGES``).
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


def load_experiment_run(experiment: str, overrides, run_dir: Path, resume: bool):
    """``(experiment config, train_cfg, world_cfg, env_factory, validation_env_factory)`` for ``piloc train``."""
    from piloc.config import load_config, train_config, world_config
    from piloc.env.build import make_env, training_maps
    from piloc.train.mappo import CONFIG_NAME

    saved = run_dir / CONFIG_NAME
    if resume and saved.exists():
        if "comm" not in OmegaConf.load(saved):
            raise ValueError(f"{saved} records only train and world settings (an older run); "
                             "resume it with piloc.train.mappo.train directly")
        experiment = str(saved)
    # piloc.train.mappo.train refuses a resume that would change the maps, plugins or rewards.
    config = load_config(experiment, overrides)
    pool = []  # the training maps, built on the first call (the long-map ranking takes seconds)

    def env_factory(world_cfg, batch_size):
        if not pool:
            maps, share = training_maps(config)
            if share is not None:
                print(f"training draw: {len(maps)} pool entries, {share:.1%} of them long maps "
                      f"(maps.long_map_share={config.maps.long_map_share})", file=sys.stderr)
            pool.append(maps)
        env = make_env(config, batch_size, split="train", maps=pool[0])
        env.config.max_steps = world_cfg.max_steps
        return env

    def validation_env_factory(world_cfg, batch_size):
        # Validation plays training-split scenarios (never the test split).
        return make_env(config, batch_size, split="train", autoreset=False)

    return config, train_config(config), world_config(config), env_factory, validation_env_factory


def _run(args: argparse.Namespace) -> int:
    from piloc.train.mappo import TrainingDiverged, train

    # The experiment is the one word without "=", wherever it stands among the overrides.
    names = [word for word in args.overrides if "=" not in word]
    if len(names) > 1:
        raise ValueError(f"name one experiment, got {names}; overrides look like key=value")
    experiment = names[0] if names else None
    overrides = [word for word in args.overrides if "=" in word]
    run_dir = Path(args.run_dir or f"runs/{time.strftime('%Y%m%d-%H%M%S')}")
    config, train_cfg, world_cfg, env_factory, validation_env_factory = load_experiment_run(
        experiment or "piloc", overrides, run_dir, args.resume)
    print(f"run folder: {run_dir}", file=sys.stderr)
    try:
        row = train(train_cfg, world_cfg, run_dir, resume=args.resume, env_factory=env_factory, experiment=config,
                    validation_env_factory=validation_env_factory)
    except TrainingDiverged as error:
        print(f"piloc train: {error}", file=sys.stderr)
        return 1
    except FileExistsError as error:
        raise ValueError(str(error)) from error
    if row:
        print(f"done: update {row['update']}, {row['agent_steps']} agent-steps, "
              f"mean return {row['episode_return']:.2f}, curriculum limit {row['curriculum_limit']}", file=sys.stderr)
    return 0


def _curve(args: argparse.Namespace) -> int:
    from piloc.pictures.curves import plot_training_curve

    print(f"wrote {plot_training_curve(args.run_dir, args.out)}")
    return 0


def _ship(args: argparse.Namespace) -> int:
    from piloc.train.ship import SELECTION_SEED, select_policy, ship_policy

    source = None
    seed = SELECTION_SEED if args.select_seed is None else args.select_seed
    if args.select:
        if args.last:
            raise SystemExit("--select chooses between policy-best.pt and policy.pt itself; leave out --last")
        source, results = select_policy(args.run_dir, args.select, seed)
        for path, result in results:
            print(f"{path.name}: SR {100 * result.success_rate:.2f}% / AS {result.average_steps:.2f} on "
                  f"{args.select} train-split scenarios (seed {seed})")
        print(f"chose {source.name}")
    for path in ship_policy(args.run_dir, args.name, args.out, best=not args.last, source=source):
        print(f"wrote {path}")
    return 0


def _convert(args: argparse.Namespace) -> int:
    from piloc.train.checkpoints import convert_file, load_verified

    for source in args.files:
        written, kind = convert_file(source, args.out if len(args.files) == 1 else None)
        load_verified(written, (kind,))
        print(f"converted {source} -> {written} ({kind}, verified)")
    return 0


def _verify(args: argparse.Namespace) -> int:
    import torch

    from piloc.train.checkpoints import HEADER_KEY, load_verified

    for path in args.files:
        load_verified(path)
        header = torch.load(path, map_location="cpu", weights_only=True)[HEADER_KEY]
        print(f"{path}: ok ({header['kind']}, sha256 {header['sha256'][:16]}...)")
    return 0


def add_commands(subparsers) -> None:
    convert = subparsers.add_parser(
        "convert-file", help="rewrite checkpoints or policies an older piloc wrote in the verified format "
                             "(unpickles them: only for files you trust)")
    convert.add_argument("files", nargs="+", help="old-format .pt files; each is rewritten in place")
    convert.add_argument("--out", default=None, help="where to write (only with one file; default: in place)")
    convert.set_defaults(handler=_convert)
    verify = subparsers.add_parser("verify-file", help="check checkpoints or policies against their checksums")
    verify.add_argument("files", nargs="+", help=".pt files")
    verify.set_defaults(handler=_verify)
    ship = subparsers.add_parser("ship-policy", help="copy a run's policy, config, metrics and curve into a "
                                                     "policies folder (piloc/policies layout)")
    ship.add_argument("run_dir", help="run folder")
    ship.add_argument("--name", required=True, help="file stem, e.g. piloc-seed2 (see piloc.studies.shipped)")
    ship.add_argument("--out", default=None, help="policies folder (default: the package's piloc/policies)")
    ship.add_argument("--last", action="store_true", help="ship policy.pt (the last update) instead of the best "
                                                          "by validation, policy-best.pt")
    ship.add_argument("--select", type=int, default=0, metavar="N",
                      help="play policy-best.pt and policy.pt on N train-split scenarios and ship the better "
                           "(higher SR, then lower AS); default 0: ship policy-best.pt")
    ship.add_argument("--select-seed", type=int, default=None,
                      help="seed of --select's scenarios; must differ from the run's train.validation_seed "
                           "(default 2000, piloc.train.ship.SELECTION_SEED)")
    ship.set_defaults(handler=_ship)
    curve = subparsers.add_parser("train-curve", help="plot a run's training curve (return, success, curriculum)")
    curve.add_argument("run_dir", help="run folder holding metrics.csv")
    curve.add_argument("--out", default="training-curve.png", help="PNG to write")
    curve.set_defaults(handler=_curve)
    parser = subparsers.add_parser("train", help="train a shared policy: MAPPO (default), or algo=qmix | algo=masac",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", help="run folder (default runs/<date-time>)")
    parser.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoint")
    parser.add_argument("overrides", nargs="*", metavar="EXPERIMENT|override",
                        help="an experiment name or YAML path (default: piloc), then group=choice or dotted.key=value")
    parser.set_defaults(handler=_run)
