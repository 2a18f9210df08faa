"""Shipping a trained policy: a run folder's policy, config, metrics and curve, in the policies layout.

``piloc ship-policy RUN_DIR --name NAME`` writes into the policies folder
(default: the package's ``piloc/policies``, which the experiment commands
read by name, :mod:`piloc.studies.shipped`):

* ``NAME.pt``: the actor of the run's best policy by validation
  (``policy-best.pt``; ``--last`` takes ``policy.pt``; ``--select N`` plays
  both on N more train-split scenarios and takes the better), actor-only;
* ``NAME.yaml``: the run's resolved experiment config (``config.yaml``);
* ``NAME-metrics.csv``: the run's per-update metrics;
* ``NAME-training-curve.png``: the curve drawn from them.

The run folder itself (checkpoints, TensorBoard logs) stays where it is.

Why ``--select``: training validates on ``train.validation_scenarios`` (128)
scenarios, where one episode is 0.8 points of SR, so the best-by-validation
update can be a lucky early one. Playing the two candidates on more
scenarios, drawn with another seed than the run's validation seed (so the
choice is not made on the scenarios that picked ``policy-best.pt``), and
never from the test split, picks between them with less noise.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from piloc.pictures.curves import plot_training_curve
from piloc.studies.common import POLICY_DIR
from piloc.train.policy import export_policy

#: The seed of ``--select``'s scenario draw (runs validate with train.validation_seed, 1000 by default).
SELECTION_SEED = 2000
CANDIDATES = ("policy-best.pt", "policy.pt")


def select_policy(run_dir, scenarios: int, seed: int = SELECTION_SEED, env=None) -> tuple[Path, list[tuple]]:
    """Play a run's best-by-validation and last policies on ``scenarios`` train-split scenarios; take the better.

    Args:
        run_dir: the run folder (``config.yaml``, ``policy-best.pt``, ``policy.pt``).
        scenarios: how many scenarios, drawn from the train split with ``seed``.
        seed: must differ from the run's ``train.validation_seed``.
        env: a ``PilocEnv`` with ``batch_size == scenarios`` and ``autoreset=False``
            to play in; default one built from the run's config on the train split.
    Returns:
        the chosen file, and (file, :class:`~piloc.train.validation.ValidationResult`)
        for each candidate. Better = higher SR, then lower AS (validation's rule);
        on a tie, the best-by-validation file.
    """
    from piloc.config import load_config
    from piloc.env.build import make_env
    from piloc.eval.policies import CheckpointPolicy
    from piloc.train.validation import Validator

    run_dir = Path(run_dir)
    if scenarios < 1:
        raise ValueError(f"--select {scenarios}: give the number of scenarios to play, at least 1")
    config = load_config(str(run_dir / "config.yaml"))
    validation_seed = int(config.train.validation_seed)
    if seed == validation_seed:
        raise ValueError(f"--select-seed {seed} is the run's train.validation_seed, which picked policy-best.pt; "
                         "choose another seed so the choice is made on fresh scenarios")
    files = [run_dir / name for name in CANDIDATES]
    for path in files:
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: --select compares {' and '.join(CANDIDATES)}")
    if env is None:
        env = make_env(config, scenarios, split="train", autoreset=False)
    validator = Validator(env, scenarios, seed, int(config.world.max_steps))
    results = [(path, validator.run(CheckpointPolicy(str(path)))) for path in files]
    chosen, best = results[0]
    for path, result in results[1:]:
        if result.better_than(best):
            chosen, best = path, result
    return chosen, results


def ship_policy(run_dir, name: str, out_dir=None, best: bool = True, source: Path | None = None) -> list[Path]:
    """Write the four files of the module doc; returns their paths.

    ``source`` ships that policy file of the run (as :func:`select_policy` chose);
    otherwise ``best`` picks ``policy-best.pt`` or ``policy.pt``.
    """
    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else POLICY_DIR
    if not name or "/" in name or name.endswith(".pt"):
        raise ValueError(f"--name {name!r} must be a plain file stem such as 'piloc-seed2'")
    if source is None:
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
