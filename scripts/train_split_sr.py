"""SR and AS of policy files on fresh training-split scenarios (never the test split).

`piloc ship-policy --select` chooses a run's file on 1,024 training-split
scenarios drawn with seed 2000, and training validates on seed 1000; this
plays any number of policy files on more scenarios of another seed, so files
of different runs can be compared before the test split is looked at:

    python scripts/train_split_sr.py piloc/policies/piloc.pt DIR/other.pt --scenarios 3072 --seed 3000

``--temperature T`` and ``--hint-offset D`` play the files through
``scripts/ensemble.py``'s ``AveragedPolicy`` with their logits divided by T or
their learned hint weight moved by D, so those evaluation settings can be
chosen here, before the test split is looked at:

    python scripts/train_split_sr.py piloc/policies/piloc.pt --scenarios 2048 --seed 3000 --temperature 0.6

``--override fallback=late-frontier`` (repeatable) plays them in another
setting of the ``piloc`` experiment, here with a fallback planner.

docs/how-to/train.md ("Long maps more often", "A sharper sample") reports what it measured.
"""

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

from piloc.config import load_config  # noqa: E402
from piloc.env.build import make_env  # noqa: E402
from piloc.eval.policies import CheckpointPolicy, env_options  # noqa: E402
from piloc.train.config import TrainConfig  # noqa: E402
from piloc.train.ship import SELECTION_SEED  # noqa: E402
from piloc.train.validation import Validator  # noqa: E402

#: Seeds whose scenarios already chose the files: training's validation and --select's.
USED_SEEDS = (TrainConfig().validation_seed, SELECTION_SEED)


def policies_for(files: list[str], temperature: float = 1.0, hint_offset: float = 0.0) -> list:
    """The evaluator policies that play ``files``: each file as it is, or, with ``temperature`` other than 1 or a
    ``hint_offset``, ``AveragedPolicy([file], temperature=..., hint_offset=...)`` of scripts/ensemble.py."""
    if temperature == 1.0 and not hint_offset:
        return [CheckpointPolicy(path) for path in files]
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ensemble import AveragedPolicy

    return [AveragedPolicy([path], temperature=temperature, hint_offset=hint_offset) for path in files]


def play(files: list[str], scenarios: int, seed: int, experiment: str = "piloc", overrides=(),
         temperature: float = 1.0, hint_offset: float = 0.0) -> list[tuple]:
    """``(file, successes, scenarios, AS)`` for each policy file, all on the same ``scenarios`` train-split scenarios.

    ``temperature`` and ``hint_offset``: how the files play (:func:`policies_for`).
    """
    if seed in USED_SEEDS:
        raise ValueError(f"--seed {seed} drew the scenarios that chose the files (validation {USED_SEEDS[0]}, "
                         f"--select {USED_SEEDS[1]}); choose another seed")
    config = load_config(experiment, list(overrides))
    policies = policies_for(files, temperature, hint_offset)
    # A file that reads the Frontier goal hint needs an env that plans it (the others ignore it).
    env = make_env(config, scenarios, split="train", autoreset=False, **env_options(*policies))
    validator = Validator(env, scenarios, seed, int(config.world.max_steps))
    rows = []
    for path, policy in zip(files, policies):
        result = validator.run(policy)
        rows.append((path, round(result.success_rate * scenarios), scenarios, result.average_steps))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="policy files (policy.pt, policy-best.pt or shipped NAME.pt)")
    parser.add_argument("--scenarios", type=int, default=3072)
    parser.add_argument("--seed", type=int, default=3000)
    parser.add_argument("--temperature", type=float, default=1.0, help="divide the files' logits by this (> 0)")
    parser.add_argument("--hint-offset", type=float, default=0.0, help="add this to each file's learned hint weight")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override of the piloc experiment the files play in, e.g. "
                             "fallback=late-frontier (repeatable)")
    args = parser.parse_args()
    rows = play(args.files, args.scenarios, args.seed, overrides=args.override, temperature=args.temperature,
                hint_offset=args.hint_offset)
    for path, successes, scenarios, steps in rows:
        print(f"{path}: SR {successes / scenarios:.2%} ({successes} of {scenarios}), AS {steps:.2f}", flush=True)


if __name__ == "__main__":
    main()
