"""``piloc maps``: rebuild, check, show and summarise the map data."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

# The repository root when running from a checkout (piloc/cli/maps.py).
_REPO_ROOT = Path(__file__).resolve().parents[2]
_CHECKOUT_DATASET = _REPO_ROOT / ".." / "shared" / "datasets" / "dungeon-maps"
DATASET_ENV = "PILOC_DUNGEON_DIR"


def default_source() -> Path | None:
    """The dungeon PNG folder to use without ``--source``: ``$PILOC_DUNGEON_DIR``,
    else ``../shared/datasets/dungeon-maps`` beside the checkout when it exists."""
    if os.environ.get(DATASET_ENV):
        return Path(os.environ[DATASET_ENV])
    return _CHECKOUT_DATASET.resolve() if _CHECKOUT_DATASET.is_dir() else None


def _source(args: argparse.Namespace) -> Path:
    if args.source is None:
        raise ValueError(
            f"no --source given, ${DATASET_ENV} is unset and {_CHECKOUT_DATASET} does not exist; "
            "pass --source DIR, a folder holding train/ and test/ PNG folders"
        )
    source = Path(args.source)
    if not source.is_dir():
        raise FileNotFoundError(f"--source {source} is not a folder; expected one holding train/ and test/ PNG folders")
    return source


def _shipped_path() -> Path:
    from piloc.maps import shipped_archive_path

    return Path(str(shipped_archive_path()))


def _build(args: argparse.Namespace) -> int:
    from piloc.maps.archive import SPLITS, read_archive, write_archive

    source = _source(args)
    out = Path(args.out) if args.out else _shipped_path()
    started = time.perf_counter()
    write_archive(source, out, workers=args.workers)
    elapsed = time.perf_counter() - started
    data = out.read_bytes()
    decoded = read_archive(data, str(out))
    counts = ", ".join(f"{len(decoded[split]['names'])} {split}" for split in SPLITS)
    print(f"wrote {out} ({len(data):,} bytes; {counts} maps) in {elapsed:.1f} s")
    return 0


def _check(args: argparse.Namespace) -> int:
    from piloc.maps.archive import (
        build_archive,
        first_difference,
        license_path_for,
        license_text,
    )

    source = _source(args)
    archive = Path(args.archive) if args.archive else _shipped_path()
    if not archive.is_file():
        raise FileNotFoundError(f"archive {archive} does not exist; run 'piloc maps build' to create it")
    started = time.perf_counter()
    rebuilt = build_archive(source, workers=args.workers)
    elapsed = time.perf_counter() - started
    difference = first_difference(archive.read_bytes(), rebuilt)
    license_path = license_path_for(archive)
    if difference is None and not license_path.is_file():
        difference = f"licence file {license_path} is missing"
    elif difference is None and license_path.read_text(encoding="utf-8") != license_text(source):
        difference = f"licence file {license_path} differs from the attribution header plus {source / 'LICENSE'}"
    if difference is None:
        print(f"OK: {archive} matches a rebuild from {source} ({len(rebuilt):,} bytes, {elapsed:.1f} s)")
        return 0
    print(f"MISMATCH: {archive} differs from a rebuild from {source}: {difference}")
    return 1


def _selected_mapset(args: argparse.Namespace):
    from piloc.maps import generate_rooms, load_dungeon, load_movingai

    if args.rooms is not None:
        count = args.sample if args.sample is not None else args.index + 1
        mapset = generate_rooms(count, size=args.size or 60, seed=args.rooms)
        # Every rooms map is an independent draw, so "a sample" is maps 0..K-1.
        indices = list(range(count)) if args.sample is not None else [args.index]
        return mapset, indices
    if args.split is not None:
        mapset = load_dungeon(args.split, size=args.size or 60)
    else:
        mapset = load_movingai(args.movingai, size=args.size)
    if args.sample is not None:
        picked = np.random.default_rng(args.seed).choice(len(mapset), size=min(args.sample, len(mapset)), replace=False)
        return mapset, [int(i) for i in picked]
    if not 0 <= args.index < len(mapset):
        raise ValueError(f"--index {args.index} is out of range; {mapset.source} has maps 0 to {len(mapset) - 1}")
    return mapset, [args.index]


def _show(args: argparse.Namespace) -> int:
    from piloc.pictures.maps import map_to_rgb, mapset_sheet, save_png

    if args.sample is not None and args.sample < 1:
        raise ValueError(f"--sample {args.sample} is not allowed; give a count >= 1")
    mapset, indices = _selected_mapset(args)
    if len(indices) == 1:
        rgb = map_to_rgb(mapset[indices[0]], scale=args.scale or 8)
    else:
        rgb = mapset_sheet(mapset, indices, columns=args.columns, scale=args.scale or 4)
    path = save_png(rgb, args.out)
    shown = ", ".join(mapset.names[i] for i in indices[:8]) + (", ..." if len(indices) > 8 else "")
    print(f"wrote {path} ({rgb.shape[1]}x{rgb.shape[0]} px): {shown}")
    return 0


def _stats(args: argparse.Namespace) -> int:
    from piloc.maps import load_dungeon

    mapset = load_dungeon(args.split)
    free = mapset.free_counts()
    rows_used = mapset.grids.any(axis=2)
    cols_used = mapset.grids.any(axis=1)
    height = mapset.size - rows_used[:, ::-1].argmax(axis=1) - rows_used.argmax(axis=1)
    width = mapset.size - cols_used[:, ::-1].argmax(axis=1) - cols_used.argmax(axis=1)
    print(f"dungeon {args.split}: {len(mapset)} maps of {mapset.size}x{mapset.size} cells")
    print(f"free cells: min {free.min()}, median {np.median(free):g}, max {free.max()}")
    print(f"free-cell bounding box: at most {height.max()} rows x {width.max()} columns")
    return 0


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``piloc maps {build,check,show,stats}`` to the top-level ``subparsers``."""
    maps = subparsers.add_parser(
        "maps", help="rebuild, check, show and summarise map data", description="Rebuild, check, show and summarise the map data."
    )
    commands = maps.add_subparsers(dest="maps_command", metavar="MAPS_COMMAND")
    commands.required = True
    source_help = (
        f"dungeon data set folder with train/ and test/ PNG folders (default: ${DATASET_ENV}, "
        "else ../shared/datasets/dungeon-maps beside the checkout)"
    )

    build = commands.add_parser("build", help="rebuild the shipped dungeon archive from the PNGs")
    build.add_argument("--source", default=default_source(), help=source_help)
    build.add_argument("--out", help="where to write the archive (default: the shipped piloc/maps/data/dungeon-maps.npz)")
    build.add_argument("--workers", type=int, default=2, help="converter processes (default: 2)")
    build.set_defaults(handler=_build)

    check = commands.add_parser("check", help="rebuild in memory and compare with the shipped archive, byte for byte")
    check.add_argument("--source", default=default_source(), help=source_help)
    check.add_argument("--archive", help="archive to compare against (default: the shipped one)")
    check.add_argument("--workers", type=int, default=2, help="converter processes (default: 2)")
    check.set_defaults(handler=_check)

    show = commands.add_parser("show", help="draw one map or a sheet of maps to a PNG")
    which = show.add_mutually_exclusive_group(required=True)
    which.add_argument("--split", choices=("train", "test"), help="a shipped dungeon split")
    which.add_argument("--movingai", metavar="PATH", help="a MovingAI .map file or a folder of them")
    which.add_argument("--rooms", metavar="SEED", type=int, help="procedural rooms maps with this seed")
    pick = show.add_mutually_exclusive_group()
    pick.add_argument("--index", type=int, default=0, help="the map to draw (default: 0)")
    pick.add_argument("--sample", type=int, metavar="K", help="draw K maps picked at random, as a sheet")
    show.add_argument("--seed", type=int, default=0, help="seed for --sample (default: 0)")
    show.add_argument("--size", type=int, help="grid side N (default: 60; MovingAI: the map's largest side)")
    show.add_argument("--scale", type=int, help="pixels per cell (default: 8 for one map, 4 for a sheet)")
    show.add_argument("--columns", type=int, default=8, help="maps per row of a sheet (default: 8)")
    show.add_argument("--out", required=True, metavar="PNG", help="the image to write")
    show.set_defaults(handler=_show)

    stats = commands.add_parser("stats", help="count, free cells and bounding size of a shipped split")
    stats.add_argument("--split", choices=("train", "test"), required=True, help="the shipped dungeon split")
    stats.set_defaults(handler=_stats)
