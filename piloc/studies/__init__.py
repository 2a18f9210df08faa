"""The paper's experiments (comparison, ablation, scalability) and a comm sweep, run as grids of evaluations.

:func:`piloc.studies.grid.run_grid` runs :class:`~piloc.studies.grid.EvalJob` lists on a
process pool or Ray Tune; each experiment module builds its jobs and writes a results folder
(:mod:`piloc.studies.report`).
"""

from piloc.studies.grid import EvalJob, run_grid

__all__ = ["EvalJob", "run_grid"]
