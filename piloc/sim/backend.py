"""Starting Taichi once per process, on the backend a config names, and what the process keeps of it.

The process-wide caches live here too: compiled kernels (:func:`compiled`)
and the lookup tables' fields (:func:`constant_field`), which must stay
under Taichi's limit of SNode trees (:data:`SNODE_TREE_LIMIT`).
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import numpy as np  # noqa: E402
import taichi as ti  # noqa: E402
import torch  # noqa: E402

BACKENDS = ("cpu", "cuda", "vulkan")

#: Folder of Taichi's offline kernel cache (default: Taichi's own, ~/.cache/taichi).
#: Point every worker of a sweep at one shared folder, and each kernel compiles once.
KERNEL_CACHE_ENV = "PILOC_KERNEL_CACHE"

_started: dict | None = None


def start_taichi(backend: str = "cpu", threads: int | None = None) -> str:
    """Initialise Taichi for this process and return the torch device for state.

    Args:
        backend: "cpu" (default), "cuda" or "vulkan".
        threads: CPU worker threads (default: all cores); results do not depend on it.

    Taichi can be initialised once per process; asking again with other
    settings is an error rather than a silent reset that would invalidate
    every compiled kernel.
    """
    global _started
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} is not known; allowed: {', '.join(BACKENDS)}")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads={threads!r} must be a positive integer or None")
    wanted = {"backend": backend, "threads": threads}
    _refuse_inside_ray()
    if _started is not None:
        if backend != _started["backend"] or (threads is not None and threads != _started["threads"]):
            raise ValueError(
                f"Taichi already runs with {_started}; this process cannot switch to {wanted}"
            )
        return _device_for(backend)
    arch = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[backend]
    options = dict(
        arch=arch,
        # Exact IEEE float32, so kernels agree with the numpy reference bit for bit.
        fast_math=False,
        default_fp=ti.f32,
        default_ip=ti.i32,
        offline_cache=True,
        log_level=ti.WARN,
    )
    if threads is not None:
        options["cpu_max_num_threads"] = threads
    options.update(_environment_options())
    ti.init(**options)
    if backend != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        device = "an NVIDIA GPU with CUDA" if backend == "cuda" else "a Vulkan device"
        raise ValueError(f"world.backend={backend} needs {device}; Taichi found none on this machine and "
                         "would fall back to the CPU: use world.backend=cpu")
    _started = wanted
    return _device_for(backend)


#: Why a process that has started or joined Ray must not run Taichi kernels.
RAY_CONFLICT = ("Taichi kernels crash (segmentation fault) in a process that has started or joined Ray, "
                "measured with Taichi 1.7.4 and Ray 2.61; run them in a child process, as piloc's Ray "
                "backends do")


def _refuse_inside_ray() -> None:
    ray = sys.modules.get("ray")
    if ray is not None and getattr(ray, "is_initialized", lambda: False)():
        raise RuntimeError(f"cannot start Taichi here: {RAY_CONFLICT}")


def _environment_options() -> dict:
    """``ti.init`` options the process environment sets (see KERNEL_CACHE_ENV)."""
    cache = os.environ.get(KERNEL_CACHE_ENV)
    if not cache:
        return {}
    os.makedirs(cache, exist_ok=True)
    return {"offline_cache_file_path": cache}


def require_cpu_backend(backend: str, who: str) -> None:
    """Refuse a GPU simulator where ``who`` (the trainer, the evaluator) computes on the CPU only.

    The simulator, MAPPO and the evaluator take ``world.backend=cuda``; the
    off-policy trainers keep their replay buffers on the CPU and read the
    simulator's tensors there, so they say so instead of failing mid-run.
    """
    if backend != "cpu":
        raise ValueError(f"world.backend={backend}: {who} runs its simulator on the CPU only in this version "
                         "(the simulator, MAPPO and the evaluator take world.backend=cuda); use world.backend=cpu")


def require_torch_backend(backend: str, who: str) -> None:
    """Refuse a backend whose tensors torch cannot hold on its device (Vulkan) where ``who`` computes with torch.

    On ``vulkan`` the simulator's tensors stay in host memory and Taichi copies
    them in and out at every launch; ``piloc bench sim`` measures that, but the
    trainer and the evaluator are built for ``cpu`` and ``cuda`` only.
    """
    if backend not in ("cpu", "cuda"):
        raise ValueError(f"world.backend={backend}: {who} runs on world.backend=cpu or cuda; "
                         f"{backend} is for the simulator and piloc bench sim")


def taichi_started() -> bool:
    """Whether :func:`start_taichi` has run in this process."""
    return _started is not None


def _device_for(backend: str) -> str:
    # Taichi's CUDA backend shares memory with torch's CUDA tensors; Vulkan
    # copies host tensors in and out at each launch.
    return "cuda" if backend == "cuda" and torch.cuda.is_available() else "cpu"


#: Every compiled Taichi kernel set of this process: (what, shape key) -> kernels.
_COMPILED: dict = {}


def compiled(what: str, key: tuple, build):
    """The kernels ``build()`` makes for ``(what, key)``, built once per process.

    The one cache of compiled kernels: the simulator's step kernels, the
    engine's search and the egocentric model's view kernels all come
    through here, each keyed by the compile-time constants they bake in.
    """
    cache_key = (what, key)
    if cache_key not in _COMPILED:
        _COMPILED[cache_key] = build()
    return _COMPILED[cache_key]


#: SNode trees a Taichi 1.7 process holds at most. Every field allocated after
#: a kernel has run becomes a tree of its own; with Taichi 1.7.4 on the CPU
#: the 513th crashes the process (a segmentation fault, not Taichi's
#: "supports up to 512 snode trees" error), measured by
#: ``tests/test_sim_backend.py``'s child process.
SNODE_TREE_LIMIT = 512

#: The lookup tables of this process in Taichi fields: (dtype, shape, bytes) -> field.
_CONSTANT_FIELDS: dict = {}


def snode_trees() -> int:
    """How many SNode trees (field allocations) this process's Taichi program holds."""
    from taichi.lang import impl

    return impl.get_runtime().prog.get_snode_tree_size()


def constant_field(values: np.ndarray, dtype):
    """A Taichi field holding ``values``, one per distinct content in the process.

    Kernels of every world shape read small constant tables (line of sight,
    mark codes) from fields. Each field costs one of the process's
    :data:`SNODE_TREE_LIMIT` SNode trees, so a process that builds many
    shapes (a sweep over world sizes) would reach the limit if every shape
    had its own (five a shape: the 103rd crashed). Shapes with the same
    view radius and time-mark settings share one field per table here.

    Args:
        values: the table, any shape; never written afterwards.
        dtype: the field's Taichi dtype, matching ``values``' kind.
    Raises:
        RuntimeError: before the allocation that would pass the limit, which
            would otherwise crash the process.
    """
    values = np.ascontiguousarray(values)
    key = (str(dtype), values.dtype.str, values.shape, values.tobytes())
    field = _CONSTANT_FIELDS.get(key)
    if field is None:
        if snode_trees() >= SNODE_TREE_LIMIT:
            raise RuntimeError(
                f"this process holds {snode_trees()} Taichi SNode trees, Taichi's limit; one more field would "
                f"crash it (Taichi {'.'.join(map(str, ti.__version__))} segfaults past {SNODE_TREE_LIMIT}). "
                f"piloc's own tables hold {len(_CONSTANT_FIELDS)} of them; allocate fewer Taichi fields in this "
                "process or run the rest in a new one")
        field = ti.field(dtype, shape=values.shape)
        field.from_numpy(values)
        _CONSTANT_FIELDS[key] = field
    return field
