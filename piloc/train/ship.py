"""Shipping a trained policy: a run folder's policy, config, metrics and curve, in the policies layout.

``piloc ship-policy RUN_DIR --name NAME`` writes into the policies folder
(default: the package's ``piloc/policies``, which the experiment commands
read by name, :mod:`piloc.studies.shipped`):

* ``NAME.pt``: the actor of the run's best policy by validation
  (``policy-best.pt``; ``--last`` takes ``policy.pt``), actor-only;
* ``NAME.yaml``: the run's resolved experiment config (``config.yaml``);
* ``NAME-metrics.csv``: the run's per-update metrics;
* ``NAME-training-curve.png``: the curve drawn from them.

The run folder itself (checkpoints, TensorBoard logs) stays where it is.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from piloc.pictures.curves import plot_training_curve
from piloc.studies.common import POLICY_DIR
from piloc.train.policy import export_policy


def ship_policy(run_dir, name: str, out_dir=None, best: bool = True) -> list[Path]:
    """Write the four files of the module doc; returns their paths."""
    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else POLICY_DIR
    if not name or "/" in name or name.endswith(".pt"):
        raise ValueError(f"--name {name!r} must be a plain file stem such as 'piloc-seed2'")
    source = run_dir / ("policy-best.pt" if best else "policy.pt")
    if not source.is_file():
        hint = " (the run had no validation; ship --last)" if best and (run_dir / "policy.pt").is_file() else ""
        raise FileNotFoundError(f"{source} does not exist{hint}")
    for needed in ("config.yaml", "metrics.csv"):
        if not (run_dir / needed).is_file():
            raise FileNotFoundError(f"{run_dir / needed} does not exist: is {run_dir} a run folder?")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [export_policy(source, out_dir / f"{name}.pt")]
    for source_name, suffix in (("config.yaml", ".yaml"), ("metrics.csv", "-metrics.csv")):
        target = out_dir / f"{name}{suffix}"
        shutil.copyfile(run_dir / source_name, target)
        written.append(target)
    written.append(plot_training_curve(run_dir, out_dir / f"{name}-training-curve.png"))
    return written
