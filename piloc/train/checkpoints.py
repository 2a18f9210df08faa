"""Files that verify themselves: checkpoints and policy files.

A piloc file is what ``torch.save`` writes, holding one dict: the content
(weights, optimiser, env state, config...) plus a ``piloc_file`` header::

    {"piloc_file": {"format_version": 2, "kind": "checkpoint" | "policy", "sha256": "..."},
     "network": {...}, "model": {...}, ...}

* **Nothing is unpickled that could run code.** Files load with
  ``torch.load(weights_only=True)``, which accepts tensors, dicts, lists,
  tuples, strings, numbers and ``None`` only. That is why random-generator
  states are stored as tensors and plain values (:func:`capture_rng`), not as
  numpy objects.
* **The content carries its checksum.** ``sha256`` is a digest of the content
  (every key, every scalar, every tensor's dtype, shape and bytes;
  :func:`content_digest`), taken when the file is written and checked on
  every load. It is a content digest rather than a digest of the file's bytes
  so that the file stays a plain ``torch.save`` file that
  ``torch.load(path, weights_only=True)`` reads.
* **A run keeps its last two good checkpoints.** :func:`save_checkpoint`
  writes the new checkpoint beside ``checkpoint.pt``, reads it back and
  verifies it, and only then keeps the current one as ``checkpoint-previous.pt``
  and renames the new one into place: a kill at any moment leaves a whole
  ``checkpoint.pt``.
  Only a file that verified is ever called "the last good checkpoint".

Every damaged case ends in :class:`DamagedFileError` (a ``ValueError``, which
the command line prints as one line) naming the file, what is wrong and what
to do. Files written before this format (no header) are refused with the
command that converts them (``piloc convert-file PATH``).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import random
import shutil
import zipfile
from pathlib import Path

import numpy as np
import torch

FORMAT_VERSION = 2
HEADER_KEY = "piloc_file"
KINDS = ("checkpoint", "policy")
PREVIOUS_CHECKPOINT_NAME = "checkpoint-previous.pt"


class DamagedFileError(ValueError):
    """A checkpoint or policy file that is missing pieces, altered, or not a piloc file."""


# ============================================================ the content digest
def content_digest(content: dict) -> str:
    """Hex sha256 of ``content``: keys, scalars, and each tensor's dtype, shape and bytes, in a fixed order.

    Raises:
        TypeError: for a value a piloc file may not hold (anything but a
            tensor, dict, list, tuple, str, bytes, bool, int, float or None),
            naming where it sits.
    """
    digest = hashlib.sha256()
    _feed(digest, content, "content")
    return digest.hexdigest()


def _feed(digest, value, where: str) -> None:
    if isinstance(value, torch.Tensor):
        flat = value.detach().cpu().contiguous().reshape(-1)
        digest.update(f"T{flat.dtype}{tuple(value.shape)};".encode())
        if flat.numel():
            digest.update(flat.view(torch.uint8).numpy().data)
    elif isinstance(value, dict):
        digest.update(f"D{len(value)};".encode())
        # Keys sorted by type then text: the digest must not depend on insertion order.
        for key in sorted(value, key=lambda key: (type(key).__name__, repr(key))):
            _feed(digest, key, where)
            _feed(digest, value[key], f"{where}[{key!r}]")
    elif isinstance(value, (list, tuple)):
        digest.update(f"{'L' if isinstance(value, list) else 'U'}{len(value)};".encode())
        for index, item in enumerate(value):
            _feed(digest, item, f"{where}[{index}]")
    elif value is None or isinstance(value, (bool, int, float, str, bytes)):
        # repr keeps the type apart (1, 1.0, True, '1') and floats exact (inf, nan, -0.0).
        digest.update(f"S{type(value).__name__}:{value!r};".encode())
    else:
        raise TypeError(f"{where} is a {type(value).__name__}; a piloc file holds only tensors, dicts, "
                        "lists, tuples, str, bytes, bool, int, float and None")


# ============================================================ writing
def save_atomic(obj, path) -> None:
    """torch.save to a temporary file in the same folder, fsync, then rename over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as handle:
        torch.save(obj, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    _sync_folder(path.parent)


def _sync_folder(folder: Path) -> None:
    """fsync a folder, so the renames in it survive a power cut."""
    directory = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def save_verified(content: dict, path, kind: str) -> None:
    """Write ``content`` with its header (module doc) to ``path``, atomically.

    Args:
        content: the file's dict; must not hold the key ``"piloc_file"``.
        kind: ``"checkpoint"`` or ``"policy"``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if HEADER_KEY in content:
        raise ValueError(f"content already holds a {HEADER_KEY!r} entry; pass the content without its header")
    header = {"format_version": FORMAT_VERSION, "kind": kind, "sha256": content_digest(content)}
    save_atomic({HEADER_KEY: header, **content}, path)


def save_checkpoint(content: dict, path) -> None:
    """Write a checkpoint, keeping the previous one, and verify what was written.

    The new file is written beside ``path`` and verified first. Only then
    does the checkpoint already at ``path`` (verified when it was written or
    resumed from) also become ``checkpoint-previous.pt`` (a hard link: it
    stays at ``path`` meanwhile), and the new file is renamed over ``path``.
    So ``path`` always holds a whole, verified checkpoint, the old or the
    new one, whenever the process is killed; renaming the old one away
    before the new one was written left a gap of a second or more with no
    ``checkpoint.pt`` at all, where a kill made a sweep start its trial over.

    Raises:
        DamagedFileError: when the file read back does not verify (a failing
            disk); ``path`` and the previous checkpoint are untouched.
    """
    path = Path(path)
    staged = path.with_name(f".{path.name}.new")
    save_verified(content, staged, "checkpoint")
    try:
        load_verified(staged, ("checkpoint",))
    except DamagedFileError:
        staged.unlink(missing_ok=True)
        raise
    if path.exists():
        second_name = path.with_name(f".{PREVIOUS_CHECKPOINT_NAME}.link")
        second_name.unlink(missing_ok=True)
        try:
            os.link(path, second_name)
        except OSError:  # a file system without hard links: a copy keeps the same bytes, more slowly
            shutil.copyfile(path, second_name)
        os.replace(second_name, path.with_name(PREVIOUS_CHECKPOINT_NAME))
    os.replace(staged, path)
    _sync_folder(path.parent)


# ============================================================ reading
def load_verified(path, kinds: tuple[str, ...] = KINDS, map_location: str = "cpu") -> dict:
    """The content of a piloc file, after checking its header and checksum.

    Args:
        path: the file.
        kinds: the kinds the caller accepts (``"checkpoint"``, ``"policy"``).

    Returns:
        The content dict, without its ``piloc_file`` header.

    Raises:
        FileNotFoundError: when ``path`` does not exist.
        DamagedFileError: for an empty, truncated, altered or foreign file, an
            old-format file, or a file of another kind; the message names the
            file, says what is wrong and what to do.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist{recovery_advice(path, kinds)}")
    size = path.stat().st_size
    if size == 0:
        raise DamagedFileError(f"{path} is empty (0 bytes): its write never finished{recovery_advice(path, kinds)}")
    try:
        saved = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        reason = _unpickler_reason(error)
        if "Unsupported global" in reason:
            raise DamagedFileError(
                f"{path} holds Python objects other than tensors and plain values, which piloc does not unpickle "
                f"(unpickling can run code; {reason}). If it is a checkpoint an older piloc wrote and you trust "
                f"it, convert it once: piloc convert-file {path}") from None
        raise DamagedFileError(f"{path} is not readable as a piloc file ({reason}): it is damaged or another "
                               f"kind of file{recovery_advice(path, kinds)}") from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError, KeyError, IndexError) as error:
        raise DamagedFileError(f"{path} is truncated or damaged ({size:,} bytes; torch.load: {_first_line(error)})"
                               f"{recovery_advice(path, kinds)}") from None
    if not isinstance(saved, dict):
        raise DamagedFileError(f"{path} holds a {type(saved).__name__}, not a piloc checkpoint or policy")
    header = saved.pop(HEADER_KEY, None)
    if header is None:
        if "network" in saved and "model" in saved:
            raise DamagedFileError(f"{path} is an old-format piloc file (no checksum); convert it once: "
                                   f"piloc convert-file {path}")
        keys = ", ".join(sorted(map(str, saved))[:5]) or "none"
        raise DamagedFileError(f"{path} is not a piloc checkpoint or policy (it has no {HEADER_KEY!r} header; "
                               f"its keys: {keys})")
    if not isinstance(header, dict) or header.get("format_version") != FORMAT_VERSION:
        version = header.get("format_version") if isinstance(header, dict) else header
        raise DamagedFileError(f"{path} has file format version {version!r}; this piloc reads version "
                               f"{FORMAT_VERSION}")
    if header.get("kind") not in kinds:
        wanted = " or ".join(kinds)
        raise DamagedFileError(f"{path} is a piloc {header.get('kind')} file; a {wanted} file is needed here")
    try:
        computed = content_digest(saved)
    except TypeError as error:
        raise DamagedFileError(f"{path}: {error}") from None
    if computed != header.get("sha256"):
        raise DamagedFileError(
            f"{path} is damaged: its content does not match the checksum written with it "
            f"(stored {str(header.get('sha256'))[:12]}..., now {computed[:12]}...){recovery_advice(path, kinds)}")
    return saved


def _unpickler_reason(error: BaseException) -> str:
    """The part of torch's weights-only refusal that says what it met (its message is a page long)."""
    text = str(error)
    marker = "WeightsUnpickler error:"
    if marker in text:
        reason = text.split(marker, 1)[1].strip().split("\n")[0].strip()
        if reason.startswith("Unsupported global:"):
            # "Unsupported global: GLOBAL numpy... was not an allowed global by default. Please use ..."
            reason = reason.split(" was not an allowed", 1)[0]
        return reason[:160]
    return _first_line(error)


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return text[0][:160] if text else type(error).__name__


def recovery_advice(path: Path, kinds: tuple[str, ...]) -> str:
    """What to do about a bad ``path``: the previous checkpoint, or where policies come from."""
    previous = path.with_name(PREVIOUS_CHECKPOINT_NAME)
    if "checkpoint" in kinds and path.name != PREVIOUS_CHECKPOINT_NAME and previous.is_file():
        return (f". The run kept its previous checkpoint; to resume from it: mv {previous} {path} "
                "(the resumed run redoes the updates after it)")
    if kinds == ("checkpoint",):
        return ". The run has no previous checkpoint; start the run again in a new --run-dir"
    return (". Re-export it from its run (piloc ship-policy RUN_DIR --name NAME) or, for a shipped policy, "
            "reinstall piloc")


# ============================================================ random generators, as plain values
def capture_rng(sampler: torch.Generator) -> dict:
    """The state of torch's, numpy's and Python's global generators and of ``sampler``, as tensors and plain values."""
    bit_generator, keys, position, has_gauss, cached_gaussian = np.random.get_state()
    version, python_state, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(), "sampler": sampler.get_state(),
        "numpy": {"bit_generator": str(bit_generator), "keys": torch.from_numpy(keys.astype(np.int64)),
                  "position": int(position), "has_gauss": int(has_gauss),
                  "cached_gaussian": float(cached_gaussian)},
        "python": {"version": int(version), "state": torch.tensor(python_state, dtype=torch.int64),
                   "gauss_next": gauss_next},
    }


def restore_rng(state: dict, sampler: torch.Generator) -> None:
    """Set the generators :func:`capture_rng` read back to ``state``."""
    torch.set_rng_state(state["torch"])
    sampler.set_state(state["sampler"])
    numpy_state = state["numpy"]
    np.random.set_state((numpy_state["bit_generator"], numpy_state["keys"].numpy().astype(np.uint32),
                         numpy_state["position"], numpy_state["has_gauss"], numpy_state["cached_gaussian"]))
    python_state = state["python"]
    random.setstate((python_state["version"], tuple(int(x) for x in python_state["state"].tolist()),
                     python_state["gauss_next"]))


# ============================================================ converting old files
def convert_file(source, destination=None) -> tuple[Path, str]:
    """Rewrite a checkpoint or policy an older piloc wrote (no header) in the verified format.

    The old file is unpickled with ``weights_only=False``, so convert only
    files you trust (ones your own runs wrote, or the repository's).

    Args:
        source: the old file.
        destination: where to write (default: over ``source``).

    Returns:
        The path written and the kind (``"checkpoint"`` or ``"policy"``).
    """
    source = Path(source)
    destination = Path(destination) if destination is not None else source
    if not source.is_file():
        raise FileNotFoundError(f"{source} does not exist")
    try:
        saved = torch.load(source, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001 - any failure means the file cannot be converted
        raise DamagedFileError(f"{source} cannot be read ({_first_line(error)}); it cannot be converted") from None
    if not isinstance(saved, dict) or "network" not in saved or "model" not in saved:
        raise DamagedFileError(f"{source} is not a piloc checkpoint or policy (no 'network' and 'model' entries)")
    if HEADER_KEY in saved:
        load_verified(source)
        raise ValueError(f"{source} is already in the verified format (version {FORMAT_VERSION}); nothing to do")
    kind = "checkpoint" if "update" in saved and "rng" in saved else "policy"
    if kind == "checkpoint":
        saved["rng"] = _rng_as_plain_values(saved["rng"])
    save_verified(saved, destination, kind)
    load_verified(destination, (kind,))
    return destination, kind


def _rng_as_plain_values(rng: dict) -> dict:
    """An old checkpoint's ``rng`` entry (numpy's and Python's state tuples) in :func:`capture_rng`'s layout."""
    bit_generator, keys, position, has_gauss, cached_gaussian = rng["numpy"]
    version, python_state, gauss_next = rng["python"]
    return {
        "torch": rng["torch"], "sampler": rng["sampler"],
        "numpy": {"bit_generator": str(bit_generator), "keys": torch.from_numpy(np.asarray(keys).astype(np.int64)),
                  "position": int(position), "has_gauss": int(has_gauss),
                  "cached_gaussian": float(cached_gaussian)},
        "python": {"version": int(version), "state": torch.tensor(python_state, dtype=torch.int64),
                   "gauss_next": None if gauss_next is None else float(gauss_next)},
    }
