"""Map data: the shipped dungeon maps, MovingAI files and procedural rooms.

Every source gives a :class:`MapSet` of ``[M, N, N]`` bool grids (True =
free cell). The dungeon maps ship inside the package
(``data/dungeon-maps.npz``), so nothing outside the repository is needed at
run time; ``piloc maps build`` rebuilds that file from the PNG folders.
"""

from __future__ import annotations

import functools
from importlib import resources

from piloc.maps.archive import (
    SPLITS,
    build_archive,
    read_archive,
    recentre,
    write_archive,
)
from piloc.maps.components import is_connected, largest_component
from piloc.maps.dungeon import convert_png
from piloc.maps.mapset import MapError, MapSet, validate_grid
from piloc.maps.movingai import load_movingai
from piloc.maps.procedural import generate_rooms

__all__ = [
    "SPLITS",
    "MapError",
    "MapSet",
    "build_archive",
    "convert_png",
    "generate_rooms",
    "is_connected",
    "largest_component",
    "load_dungeon",
    "load_movingai",
    "shipped_archive_path",
    "validate_grid",
    "write_archive",
]

ARCHIVE_NAME = "dungeon-maps.npz"
#: :func:`piloc.maps.archive.archive_digest` of the shipped archive: a copy that
#: does not match was altered or damaged after it was built.
ARCHIVE_SHA256 = "570e15540431fe45d42a7ca99e98f369cca45f5e4648d7879f8880e3d639fda9"
RESTORE_HINT = ("restore it: piloc maps build --source DIR (DIR holds the dungeon train/ and test/ PNG folders), "
                "or reinstall piloc")


def shipped_archive_path():
    """The shipped archive as an ``importlib.resources`` traversable (a ``Path`` for a normal install)."""
    return resources.files(__name__) / "data" / ARCHIVE_NAME


@functools.lru_cache(maxsize=1)
def _shipped_archive() -> dict:
    """The shipped archive, decoded after checking it against :data:`ARCHIVE_SHA256`.

    Raises:
        MapError: when the file is missing or does not verify, naming it and how to restore it.
    """
    path = shipped_archive_path()
    if not path.is_file():
        raise MapError(f"the shipped map archive {path} is missing; {RESTORE_HINT}")
    try:
        return read_archive(path.read_bytes(), str(path), ARCHIVE_SHA256)
    except MapError as error:
        raise MapError(f"{error}; {RESTORE_HINT}") from None


@functools.lru_cache(maxsize=8)
def load_dungeon(split: str = "train", size: int = 60) -> MapSet:
    """The shipped dungeon maps of one split.

    Args:
        split: ``"train"`` (5,663 maps) or ``"test"`` (5,218 maps).
        size: grid side ``N``; maps are re-centred exactly as converting the
            PNGs at that size would place them.

    Returns:
        A cached, read-only :class:`MapSet` of ``[M, size, size]`` bool grids.

    Raises:
        ValueError: for an unknown split or a size that is not a positive int.
        MapError: when a map does not fit ``size x size`` (the largest is
            40 rows x 56 columns).
    """
    if split not in SPLITS:
        raise ValueError(f"unknown dungeon split {split!r}; allowed: {', '.join(repr(s) for s in SPLITS)}")
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ValueError(f"size must be a positive int, got {size!r}")
    archive = _shipped_archive()
    data = archive[split]
    names = tuple(str(name) for name in data["names"])
    grids = recentre(data["grids"], data["shapes"], names, size)
    return MapSet(grids, names, f"piloc.maps/data/{ARCHIVE_NAME} ({split})")
