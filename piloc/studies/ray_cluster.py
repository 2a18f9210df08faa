"""Connecting to Ray: a local instance or a cluster, with the settings every piloc worker needs.

Both Ray paths (evaluation grids in :mod:`piloc.studies.grid`, training
sweeps in :mod:`piloc.studies.sweep`) start Ray through :func:`connect`, so
they share three things:

* where Ray runs: ``address`` (``--address``), else ``RAY_ADDRESS``, else a
  local instance on this machine's cores;
* the workers' environment: no Taichi version check (no network) and, when
  ``PILOC_KERNEL_CACHE`` is set, one shared Taichi kernel cache folder;
* clear errors: Ray not installed, a cluster that cannot be reached, or a
  process that already runs Taichi kernels (they segfault in a process that
  has joined Ray, so all Taichi work of a Ray path runs in child processes).
"""

from __future__ import annotations

import os
from pathlib import Path

from piloc.sim.backend import KERNEL_CACHE_ENV, RAY_CONFLICT, taichi_started


def missing_message(what: str, instead: str) -> str:
    """What to tell a user whose ``what`` needs Ray when it is not installed, and the way without it."""
    return (f"{what} needs Ray Tune, which is not installed; install it with pip install \"piloc[ray]\" "
            f"(or pip install \"ray[tune]\"), or use {instead}")


def import_ray(what: str = "this", instead: str = "a backend without Ray"):
    """``(ray, ray.tune)``, or a RuntimeError saying how to install them (:func:`missing_message`)."""
    try:
        import ray
        from ray import tune
    except ImportError as error:
        raise RuntimeError(missing_message(what, instead)) from error
    return ray, tune


def worker_environment() -> dict[str, str]:
    """Environment variables for every Ray worker piloc starts."""
    env = {"TI_SKIP_VERSION_CHECK": "ON"}
    cache = os.environ.get(KERNEL_CACHE_ENV)
    if cache:
        env[KERNEL_CACHE_ENV] = str(Path(cache).expanduser().resolve())
    return env


def connect(address: str | None = None, num_cpus: int | None = None):
    """Start or join Ray and return the ``ray`` module.

    Args:
        address: a cluster's address (``HOST:6379``, ``ray://HOST:10001`` or
            ``auto``); None: ``RAY_ADDRESS`` when set, else a new local instance.
        num_cpus: CPUs of a new local instance (default: all); ignored when joining a cluster.
    Raises:
        RuntimeError: Ray is missing, the cluster at ``address`` cannot be reached, or
            this process already runs Taichi kernels (they would crash once it joins Ray).
    """
    ray, _ = import_ray()
    if taichi_started():
        raise RuntimeError(f"cannot join Ray from this process, which already runs Taichi kernels: {RAY_CONFLICT}")
    if ray.is_initialized():
        return ray
    target = address or os.environ.get("RAY_ADDRESS") or None
    options = dict(runtime_env={"env_vars": worker_environment()}, include_dashboard=False,
                   log_to_driver=False)
    if target is None and num_cpus is not None:
        options["num_cpus"] = num_cpus
    try:
        if target is not None:
            _probe(target)
        ray.init(address=target, **options)
    except Exception as error:  # Ray raises ConnectionError, RuntimeError or its own types here
        where = f"the Ray cluster at {target!r}" if target else "a local Ray instance"
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise RuntimeError(
            f"could not start or reach {where}: {reason}. Start a cluster with `ray start --head` on the head node "
            "(and `ray start --address HEAD:6379` on each worker), then pass --address HEAD:6379 (or set "
            "RAY_ADDRESS); leave both out for a local instance"
        ) from error
    return ray


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast when nothing listens at ``HOST:PORT`` (Ray itself retries for minutes)."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if address == "auto" or not sep or not port.isdigit():
        return  # "auto", or a form Ray resolves itself
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise ConnectionError(f"nothing answers at {host}:{port} ({error.strerror or error})") from None


def run_config(tune, name: str, storage: str | Path, **values):
    """``tune.RunConfig`` (``ray.train.RunConfig`` before Ray 2.40) writing under ``storage/name``."""
    run_config_type = getattr(tune, "RunConfig", None)
    if run_config_type is None:
        from ray.train import RunConfig as run_config_type
    return run_config_type(name=name, storage_path=str(Path(storage).resolve()), verbose=0, **values)
