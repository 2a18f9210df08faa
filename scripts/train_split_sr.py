"""SR and AS of policy files on fresh training-split scenarios (never the test split).

`piloc ship-policy --select` chooses a run's file on 1,024 training-split
scenarios drawn with seed 2000, and training validates on seed 1000; this
plays any number of policy files on more scenarios of another seed, so files
of different runs can be compared before the test split is looked at:

    python scripts/train_split_sr.py piloc/policies/piloc.pt DIR/other.pt --scenarios 3072 --seed 3000

docs/how-to/train.md ("Long maps more often") reports what it measured.
"""

import argparse
import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

from piloc.config import load_config  # noqa: E402
from piloc.env.build import make_env  # noqa: E402
from piloc.eval.policies import CheckpointPolicy  # noqa: E402
from piloc.train.config import TrainConfig  # noqa: E402
from piloc.train.ship import SELECTION_SEED  # noqa: E402
from piloc.train.validation import Validator  # noqa: E402

#: Seeds whose scenarios already chose the files: training's validation and --select's.
USED_SEEDS = (TrainConfig().validation_seed, SELECTION_SEED)


def play(files: list[str], scenarios: int, seed: int, experiment: str = "piloc", overrides=()) -> list[tuple]:
    """``(file, successes, scenarios, AS)`` for each policy file, all on the same ``scenarios`` train-split scenarios."""
    if seed in USED_SEEDS:
        raise ValueError(f"--seed {seed} drew the scenarios that chose the files (validation {USED_SEEDS[0]}, "
                         f"--select {USED_SEEDS[1]}); choose another seed")
    config = load_config(experiment, list(overrides))
    policies = [CheckpointPolicy(path) for path in files]
    # A file that reads the Frontier goal hint needs an env that plans it (the others ignore it).
    hinted = any(policy.reads_goal_hint for policy in policies)
    env = make_env(config, scenarios, split="train", autoreset=False, goal_hint=True if hinted else None)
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
    args = parser.parse_args()
    for path, successes, scenarios, steps in play(args.files, args.scenarios, args.seed):
        print(f"{path}: SR {successes / scenarios:.2%} ({successes} of {scenarios}), AS {steps:.2f}", flush=True)


if __name__ == "__main__":
    main()
