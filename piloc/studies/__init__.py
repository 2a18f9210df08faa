"""The paper's experiments (comparison, ablation, scalability) and a comm sweep, run as grids of evaluations;
grids of training runs.

:func:`piloc.studies.grid.run_grid` runs :class:`~piloc.studies.grid.EvalJob` lists on a
process pool or Ray workers; each experiment module builds its jobs and writes a results folder
(:mod:`piloc.studies.report`). :mod:`piloc.studies.sweep` runs grids of ``piloc train`` runs
one after another or as Ray Tune trials, and :mod:`piloc.studies.ray_cluster` starts or joins Ray.
"""

from piloc.studies.grid import EvalJob, run_grid

__all__ = ["EvalJob", "run_grid"]
