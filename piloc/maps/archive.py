"""The shipped dungeon archive: both splits, bit-packed, in one ``.npz``.

Layout (entries in this order; each a ``.npy`` array):

- ``format_version``: int64 scalar, 1.
- ``size``: int64 scalar ``N``, the side of every grid.
- ``{split}_names`` for ``split`` in ``train``, ``test``: ``[M]`` unicode,
  e.g. ``"dungeon/train/img_1"``, sorted by the numeric id in the file name
  (ties, such as ``1.png`` and ``img_1.png`` in the train folder, by name).
- ``{split}_grids``: ``[M, ceil(N*N/8)]`` uint8, ``np.packbits`` of the
  ``[M, N*N]`` grids, row-major, True = free.
- ``{split}_shapes``: ``[M, 2]`` int16, the ``(h, w)`` block grid of each map
  before centring, so that :func:`recentre` can place a map in another size
  exactly as a fresh conversion would.

Reading checks each entry's CRC-32 and, for the shipped file, a content
digest recorded in the package (:func:`archive_digest`); a damaged file is a
:class:`MapError` naming it.

The zip is written by hand, not by ``np.savez``: fixed entry times, order,
permissions and compression level make a rebuild give the same bytes, which
``piloc maps check`` relies on. ``np.load`` reads it like any ``.npz``.
"""

from __future__ import annotations

import functools
import hashlib
import io
import re
import zipfile
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from piloc.maps.dungeon import convert_png_with_shape
from piloc.maps.mapset import MapError

SPLITS = ("train", "test")
FORMAT_VERSION = 1
_ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)
# Below this many images a process pool costs more to start than it saves.
_POOL_MIN_FILES = 64

LICENSE_HEADER = """\
Dungeon maps: attribution and licence
=====================================

piloc/maps/data/dungeon-maps.npz is derived from the dungeon map images
(train and test PNG folders) of the DRL_robot_exploration project by the
Robust Field Autonomy Lab (https://github.com/RobustFieldAutonomyLab/DRL_robot_exploration),
the data set cited by the PILOC paper as [chen2019self]. Each image was
converted to a 60x60 occupancy grid (10x10-pixel cells, largest 4-connected
free region kept) and bit-packed; `piloc maps build` reproduces the file from
the original images. The images' licence follows, unchanged.

--------------------------------------------------------------------------------

"""


def dungeon_pngs(split_dir: Path) -> list[Path]:
    """The ``*.png`` files of one split folder, sorted by (numeric id, name).

    Raises:
        MapError: when the folder is missing, holds no PNG, or a file name
            has no number in it.
    """
    if not split_dir.is_dir():
        raise MapError(f"dungeon split folder {split_dir} does not exist; expected a folder of PNG images")
    keyed = []
    for path in split_dir.glob("*.png"):
        numbers = re.findall(r"\d+", path.stem)
        if not numbers:
            raise MapError(f"{path}: dungeon image names must hold a numeric id, like 12.png or img_10000.png")
        keyed.append(((int(numbers[-1]), path.stem), path))
    if not keyed:
        raise MapError(f"dungeon split folder {split_dir} holds no .png file")
    return [path for _, path in sorted(keyed)]


def convert_split(dataset_dir: str | Path, split: str, size: int = 60, workers: int = 2):
    """Convert every PNG of ``dataset_dir/split``.

    Returns:
        ``names`` (list of str), ``grids`` (``[M, size, size]`` bool) and
        ``shapes`` (``[M, 2]`` int16), in archive order.
    """
    paths = dungeon_pngs(Path(dataset_dir) / split)
    convert = functools.partial(convert_png_with_shape, size=size)
    if workers > 1 and len(paths) >= _POOL_MIN_FILES:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(convert, paths, chunksize=64))
    else:
        results = [convert(path) for path in paths]
    names = [f"dungeon/{split}/{path.stem}" for path in paths]
    grids = np.stack([grid for grid, _ in results])
    shapes = np.asarray([shape for _, shape in results], dtype=np.int16)
    return names, grids, shapes


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.asarray(array), version=(1, 0), allow_pickle=False)
    return buffer.getvalue()


def _zip_bytes(entries: list[tuple[str, bytes]]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in entries:
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            # ZipInfo fills these from the running platform; fix them.
            info.create_system = 3
            info.external_attr = 0o644 << 16
            archive.writestr(info, data, compresslevel=9)
    return buffer.getvalue()


def pack_archive(splits: dict[str, tuple[list[str], np.ndarray, np.ndarray]], size: int) -> bytes:
    """Serialise converted splits (``{split: (names, grids, shapes)}``, every
    split of :data:`SPLITS`) to archive bytes."""
    entries = [("format_version.npy", _npy_bytes(np.int64(FORMAT_VERSION))), ("size.npy", _npy_bytes(np.int64(size)))]
    for split in SPLITS:
        names, grids, shapes = splits[split]
        longest = max((len(name) for name in names), default=1)
        flat = np.asarray(grids, dtype=bool).reshape(len(names), size * size)
        entries += [
            (f"{split}_names.npy", _npy_bytes(np.asarray(names, dtype=f"<U{longest}"))),
            (f"{split}_grids.npy", _npy_bytes(np.packbits(flat, axis=1))),
            (f"{split}_shapes.npy", _npy_bytes(np.asarray(shapes, dtype="<i2").reshape(len(names), 2))),
        ]
    return _zip_bytes(entries)


def build_archive(dataset_dir: str | Path, size: int = 60, workers: int = 2) -> bytes:
    """Convert ``dataset_dir/train/*.png`` and ``dataset_dir/test/*.png`` to archive bytes.

    The same PNGs always give the same bytes (for one zlib build).
    """
    splits = {split: convert_split(dataset_dir, split, size, workers) for split in SPLITS}
    return pack_archive(splits, size)


def license_text(dataset_dir: str | Path) -> str:
    """The attribution header followed by ``dataset_dir/LICENSE``, as shipped beside the archive."""
    license_path = Path(dataset_dir) / "LICENSE"
    if not license_path.is_file():
        raise MapError(f"{license_path} does not exist; the dungeon data set's BSD-3-Clause LICENSE must ship with derived files")
    return LICENSE_HEADER + license_path.read_text(encoding="utf-8")


def license_path_for(archive_path: str | Path) -> Path:
    """Where the licence of ``archive_path`` lives: ``LICENSE-<stem>.txt`` beside it."""
    archive_path = Path(archive_path)
    return archive_path.with_name(f"LICENSE-{archive_path.stem}.txt")


def write_archive(dataset_dir: str | Path, out_path: str | Path, size: int = 60, workers: int = 2) -> Path:
    """Build the archive from ``dataset_dir`` and write it to ``out_path``,
    with the data set's licence beside it (:func:`license_path_for`); returns ``out_path``."""
    text = license_text(dataset_dir)
    data = build_archive(dataset_dir, size, workers)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_bytes(data)
    license_path_for(out_path).write_text(text, encoding="utf-8")
    return out_path


def archive_digest(data: bytes, source: str = "archive") -> str:
    """Hex sha256 of an archive's content: each entry's name and uncompressed bytes, in order.

    A digest of the content rather than of the zip's bytes, so that a rebuild
    whose zlib compresses differently still matches.

    Raises:
        MapError: when ``data`` is not a readable archive, naming ``source``.
    """
    digest = hashlib.sha256()
    for name, entry in _entries(data, source).items():
        digest.update(f"{name}:{len(entry)};".encode())
        digest.update(entry)
    return digest.hexdigest()


def _entries(data: bytes, source: str) -> dict[str, bytes]:
    """Every entry of the archive zip, uncompressed (each checked against its CRC-32)."""
    if not data:
        raise MapError(f"{source} is empty (0 bytes)")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            return {info.filename: archive.read(info) for info in archive.infolist()}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as error:
        raise MapError(f"{source} is damaged or truncated ({len(data):,} bytes; {error})") from None


def read_archive(data: bytes, source: str = "archive", expected_sha256: str | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Decode archive bytes, checking every entry's CRC-32 and, when given, the content digest.

    Args:
        data: the archive file's bytes.
        source: what to call it in errors (its path).
        expected_sha256: the :func:`archive_digest` it must have (the shipped
            archive's is recorded in :mod:`piloc.maps`).

    Returns:
        ``{split: {"names": [M] str, "grids": [M, N, N] bool, "shapes": [M, 2] int16}}``
        plus ``"size"``: the stored ``N`` (an int).

    Raises:
        MapError: for an empty, truncated, altered or foreign file, naming ``source``.
    """
    entries = _entries(data, source)
    if expected_sha256 is not None:
        digest = archive_digest(data, source)
        if digest != expected_sha256:
            raise MapError(f"{source} does not match the checksum recorded in piloc (sha256 {digest[:12]}..., "
                           f"expected {expected_sha256[:12]}...): the file was altered or damaged")

    def array(name: str) -> np.ndarray:
        entry = entries.get(f"{name}.npy")
        if entry is None:
            raise MapError(f"{source} is not a piloc map archive: it has no {name}.npy entry")
        try:
            return np.lib.format.read_array(io.BytesIO(entry), allow_pickle=False)
        except (ValueError, EOFError, OSError) as error:
            raise MapError(f"{source}: entry {name}.npy is not a readable array ({error})") from None

    version = int(array("format_version"))
    if version != FORMAT_VERSION:
        raise MapError(f"{source} has format_version {version}; this piloc reads version {FORMAT_VERSION}")
    size = int(array("size"))
    decoded: dict = {"size": size}
    for split in SPLITS:
        names, packed, shapes = array(f"{split}_names"), array(f"{split}_grids"), array(f"{split}_shapes")
        if packed.ndim != 2 or len(packed) != len(names) or shapes.shape != (len(names), 2):
            raise MapError(f"{source}: the {split} entries disagree ({len(names)} names, grids {packed.shape}, "
                           f"shapes {shapes.shape})")
        grids = np.unpackbits(packed, axis=1, count=size * size).reshape(len(names), size, size).astype(bool)
        decoded[split] = {"names": names, "grids": grids, "shapes": shapes}
    return decoded


def recentre(grids: np.ndarray, shapes: np.ndarray, names, size: int) -> np.ndarray:
    """Move maps converted at one size into ``size x size`` grids.

    Args:
        grids: ``[M, S, S]`` bool, as converted at size ``S``.
        shapes: ``[M, 2]`` int, each map's ``(h, w)`` block grid.
        names: ``M`` names, for the error message.
        size: the new side.

    Returns:
        ``[M, size, size]`` bool, equal to converting the PNGs at ``size``.

    Raises:
        MapError: naming the first map whose block grid does not fit.
    """
    old = grids.shape[1]
    if size == old:
        return grids
    out = np.zeros((len(grids), size, size), dtype=bool)
    for index, (height, width) in enumerate(np.asarray(shapes, dtype=np.int64)):
        if height > size or width > size:
            too_big = int(np.count_nonzero((shapes[:, 0] > size) | (shapes[:, 1] > size)))
            raise MapError(
                f"{names[index]}: map is {height}x{width} cells (rows x columns); it does not fit a "
                f"{size}x{size} grid ({too_big} maps of this split do not; the largest needs {int(shapes.max())})"
            )
        top, left = (old - height) // 2, (old - width) // 2
        new_top, new_left = (size - height) // 2, (size - width) // 2
        out[index, new_top : new_top + height, new_left : new_left + width] = grids[
            index, top : top + height, left : left + width
        ]
    return out


def first_difference(expected: bytes, actual: bytes) -> str | None:
    """Describe the first way ``actual`` archive bytes differ from ``expected``; ``None`` when equal."""
    if expected == actual:
        return None
    try:
        want, got = read_archive(expected), read_archive(actual)
    except Exception as error:  # noqa: BLE001 - any decode failure is the difference to report
        return f"archives differ and one does not decode: {error}"
    if want["size"] != got["size"]:
        return f"size differs: expected {want['size']}, got {got['size']}"
    for split in SPLITS:
        w, g = want[split], got[split]
        if len(w["names"]) != len(g["names"]):
            return f"{split}: expected {len(w['names'])} maps, got {len(g['names'])}"
        for field in ("names", "shapes", "grids"):
            mismatch = np.flatnonzero(
                [not np.array_equal(a, b) for a, b in zip(w[field], g[field])]
            )
            if mismatch.size:
                i = int(mismatch[0])
                return f"{split}: {field} of map {i} ({w['names'][i]}) differ ({mismatch.size} maps differ in {field})"
    first = next((i for i, (a, b) in enumerate(zip(expected, actual)) if a != b), min(len(expected), len(actual)))
    return (
        f"contents are equal but bytes differ from offset {first} ({len(expected)} vs {len(actual)} bytes): "
        "probably another zlib or numpy build compressed or framed them differently"
    )
