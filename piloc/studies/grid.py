"""Running many evaluations: :class:`EvalJob` and :func:`run_grid` on a process pool or Ray Tune.

A job is plain data (experiment name, overrides, policy name, checkpoint,
eval settings), so it pickles to a worker process or a Ray trial, which
rebuilds the config, the policy and the env itself. Every backend runs
:func:`run_job` and hands back ``EvalResult.to_dict()``, so one code path
serves all of them:

* ``process`` (default): ``concurrent.futures.ProcessPoolExecutor`` with
  ``spawn``ed workers; each worker limits torch to one thread and Taichi to
  ``cpu_count // workers`` threads.
* ``ray``: ``workers`` Ray actors on a local instance or a cluster
  (``address``), each with ``cpu_count // workers`` CPUs and one child
  process it reuses for all its jobs, like the process pool (optional
  extra: ``pip install "piloc[ray]"``). Results come back through Ray, so
  no shared file system is needed; per-run files are written where the job
  runs. Each node compiles the kernels once into Taichi's offline cache
  (``PILOC_KERNEL_CACHE`` names a shared one).
* ``serial``: in this process, one job after another (debugging, tests).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from piloc.eval.runner import EvalResult
from piloc.studies import ray_cluster

BACKENDS = ("process", "ray", "serial")

RAY_MISSING = ray_cluster.missing_message("--backend ray", "--backend process")


@dataclass
class EvalJob:
    """One evaluation of a grid.

    Attributes:
        key: unique name; also the run folder's name under ``runs/``.
        experiment: experiment config name or YAML path.
        overrides: ``key=value`` / ``group=choice`` overrides of that config.
        policy: a key of :data:`piloc.eval.policies.POLICIES`.
        checkpoint: file for ``policy="checkpoint"``.
        eval: :class:`~piloc.eval.config.EvalConfig` fields that win over the config's.
        labels: what the experiment groups results by (method, variant, value, seed...).
        out_dir: when set, the run writes ``results.json`` and ``episodes.csv`` here.
    """

    key: str
    experiment: str = "piloc"
    overrides: list[str] = field(default_factory=list)
    policy: str = "frontier"
    checkpoint: str | None = None
    eval: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)
    out_dir: str | None = None


def run_job(job: EvalJob) -> dict:
    """Run one job here and return its ``EvalResult.to_dict()`` (labels included)."""
    from piloc.config import load_config
    from piloc.eval.config import eval_config
    from piloc.eval.policies import make_policy
    from piloc.eval.runner import evaluate

    config = load_config(job.experiment, list(job.overrides))
    eval_cfg = eval_config(config, **job.eval)
    policy = make_policy(job.policy, job.checkpoint, seed=eval_cfg.seed, deterministic=eval_cfg.deterministic,
                         device=eval_cfg.device)
    result = evaluate(config, policy, eval_cfg)
    result.labels = dict(job.labels, key=job.key)
    if job.out_dir:
        result.to_json(Path(job.out_dir) / "results.json")
        result.to_csv(Path(job.out_dir) / "episodes.csv")
    return result.to_dict()


def run_grid(jobs: Sequence[EvalJob], backend: str = "process", workers: int = 2,
             log: Callable[[str], None] | None = print, address: str | None = None) -> list[EvalResult]:
    """Run every job and return the results in job order.

    Args:
        jobs: the evaluations; keys must be unique.
        backend: "process", "ray" or "serial" (module doc).
        workers: evaluations at once.
        log: called with one line per finished job (None for silence).
        address: the Ray cluster to run on (backend "ray"; default: ``RAY_ADDRESS``, else a local instance).
    Raises:
        RuntimeError naming the failed job, or (backend "ray") telling how to install Ray.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} is not known; allowed: {', '.join(BACKENDS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers={workers!r} must be an integer >= 1")
    keys = [job.key for job in jobs]
    if len(set(keys)) != len(keys):
        duplicate = next(key for key in keys if keys.count(key) > 1)
        raise ValueError(f"job keys must be unique; {duplicate!r} appears more than once")
    if not jobs:
        return []
    threads = max(1, (os.cpu_count() or 1) // workers)
    if backend != "serial":
        # Workers (and Ray trials, which may change folder) get absolute paths and a thread budget.
        jobs = [_with_threads(_absolute(job), threads) for job in jobs]
    started = time.perf_counter()
    finished = 0

    def done(index: int, payload: dict) -> EvalResult:
        nonlocal finished
        result = EvalResult.from_dict(payload)
        finished += 1
        if log is not None:
            sr, steps = result.metrics["SR"].value, result.metrics["AS"].value
            log(f"  [{finished}/{len(jobs)}] {jobs[index].key}: SR {100 * sr:.1f}%  AS {steps:.2f}  "
                f"({result.wall_time_s:.1f} s; {time.perf_counter() - started:.0f} s elapsed)")
        return result

    if backend == "serial":
        return [done(i, run_job(job)) for i, job in enumerate(jobs)]
    if backend == "process":
        return _run_processes(jobs, workers, threads, done)
    return _run_ray(jobs, workers, threads, done, address)


def _absolute(job: EvalJob) -> EvalJob:
    def resolved(path):
        return str(Path(path).resolve()) if path else path

    experiment = job.experiment
    if Path(experiment).suffix in (".yaml", ".yml") and Path(experiment).exists():
        experiment = resolved(experiment)
    return EvalJob(**{**asdict(job), "experiment": experiment, "checkpoint": resolved(job.checkpoint),
                      "out_dir": resolved(job.out_dir)})


def _with_threads(job: EvalJob, threads: int) -> EvalJob:
    if job.eval.get("threads") is not None:
        return job
    return EvalJob(**{**asdict(job), "eval": dict(job.eval, threads=threads)})


def _init_worker(threads: int) -> None:
    os.environ["TI_SKIP_VERSION_CHECK"] = "ON"
    import torch

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set in this process
        pass


def _run_processes(jobs, workers, threads, done) -> list[EvalResult]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    results: list[EvalResult | None] = [None] * len(jobs)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context,
                             initializer=_init_worker, initargs=(threads,)) as pool:
        futures = {pool.submit(run_job, job): i for i, job in enumerate(jobs)}
        for future in as_completed(futures):
            i = futures[future]
            try:
                payload = future.result()
            except Exception as error:
                for other in futures:
                    other.cancel()
                raise RuntimeError(f"evaluation {jobs[i].key!r} failed: {error}") from error
            results[i] = done(i, payload)
    return results


class _RayEvalWorker:
    """A Ray actor that runs jobs in a child process of its own, started once and reused.

    Taichi's kernels crash in a process that has started or joined Ray
    (:data:`piloc.sim.backend.RAY_CONFLICT`), so the actor only hands jobs to
    a ``spawn``ed child, as the process pool does.
    """

    def __init__(self, threads: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_init_worker, initargs=(threads,))

    def run(self, index: int, job: EvalJob) -> tuple[int, dict | None, str | None]:
        try:
            return index, self.pool.submit(run_job, job).result(), None
        except Exception as error:  # handed back, so the driver can name the job
            return index, None, f"{type(error).__name__}: {error}"


def _run_ray(jobs, workers, threads, done, address) -> list[EvalResult]:
    ray_cluster.import_ray("--backend ray", "--backend process")
    ray = ray_cluster.connect(address)
    from ray.util import ActorPool

    # A worker that dies (node lost, out of memory) is restarted and its job retried once.
    worker = ray.remote(num_cpus=threads, max_restarts=1, max_task_retries=1)(_RayEvalWorker)
    actors = [worker.remote(threads) for _ in range(min(workers, len(jobs)))]
    results: list[EvalResult | None] = [None] * len(jobs)
    try:
        pool = ActorPool(actors)
        for index, payload, error in pool.map_unordered(lambda actor, item: actor.run.remote(*item),
                                                        list(enumerate(jobs))):
            if error is not None:
                raise RuntimeError(f"evaluation {jobs[index].key!r} failed on Ray: {error}")
            results[index] = done(index, payload)
    finally:
        for actor in actors:
            ray.kill(actor)
    return results
