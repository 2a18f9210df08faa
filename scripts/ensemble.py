"""Are the learned policy's failures a file's bad luck? Each file's failed scenarios, their overlap, and the files averaged.

Plays SPEC's evaluation protocol (250 test scenarios per eval seed) with
every policy file, then with one policy that averages the files' action
probabilities (each agent still decides from its own observation, so
execution stays decentralised; it costs one forward pass per file), and
optionally Frontier on the same scenarios (and, with ``--hint-offset``, the
files with their learned plan-hint weight moved by that much):

    python scripts/ensemble.py piloc/policies/piloc.pt piloc/policies/piloc-seed2.pt \
        piloc/policies/piloc-seed3.pt --seeds 0 1 2 3 4 5 6 7 8 9 10 11 --frontier

It prints each file's failures, how many scenarios one, two, ... files
failed, the averaged policy's failures, and, with ``--frontier``, the
averaged policy against Frontier scenario by scenario (McNemar's exact p).
Sampled actions use the evaluator's draws (``piloc.eval.policies``), so the
averaged policy of a single file acts exactly as that file does.

    python scripts/ensemble.py piloc/policies/piloc.pt --seeds 0 1 2 3 4 5 6 7 8 9 10 11 --hint-offset 1

plays the file as it is, then with ``hint_weight + 1``: does the actor
follow its plan hint too little or too much? ``--temperature T`` likewise
plays each file a second time with its logits divided by ``T``: are the
sampled policy's failures draws that a sharper policy would not make?

docs/how-to/train.md ("Three files averaged", "A sharper sample") reports what it measured.
"""

import argparse
import os
from collections import Counter
from types import SimpleNamespace

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import torch  # noqa: E402

from piloc.config import load_config  # noqa: E402
from piloc.eval.config import eval_config  # noqa: E402
from piloc.eval.paired import sign_test  # noqa: E402
from piloc.eval.policies import (  # noqa: E402
    CheckpointPolicy,
    FrontierBaseline,
    env_options,
    goal_hint_settings,
    sample_draws,
)
from piloc.eval.runner import evaluate  # noqa: E402
from piloc.train.policy import inverse_cdf_sample, load_model  # noqa: E402


class AveragedPolicy:
    """One policy acting with the mean of several files' action probabilities (the evaluator's Policy protocol).

    Args:
        paths: policy files of MAPPO-trained actors (a QMIX file's outputs are
            Q-values, not logits, and are refused).
        deterministic: the most probable move of the mean; otherwise a sample
            of it at the evaluator's hashed draws for ``seed``.
        seed: the sampling stream (the evaluator passes ``eval.seed``).
        hint_offset: added to each actor's learned plan-hint weight (the
            ``hint_weight * hint`` term of ``HintBiasedNet``); 0 leaves the
            files as trained. A file without that weight is refused.
        temperature: divides every file's logits before the softmax; below 1
            a sample is nearer the most probable move, 1 leaves the files as
            trained (must be > 0; the greedy limit is ``deterministic``).
    """

    def __init__(self, paths: list[str], deterministic: bool = False, seed: int = 0, hint_offset: float = 0.0,
                 temperature: float = 1.0):
        if not paths:
            raise ValueError("AveragedPolicy needs at least one policy file")
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}; for the most probable move use deterministic")
        self.temperature = float(temperature)
        self.models = [load_model(path) for path in paths]
        for path, model in zip(paths, self.models):
            if model.trained_by == "qmix":
                raise ValueError(f"{path} is a QMIX file: its outputs are Q-values, which have no probabilities to average")
            if hint_offset:
                weight = getattr(getattr(model, "actor", None), "hint_weight", None)
                if weight is None:
                    raise ValueError(f"{path}: its actor has no learned plan-hint weight to offset "
                                     "(models with plan_hint_bias, such as the default egocentric-lean, have one)")
                with torch.no_grad():
                    weight += float(hint_offset)
        self.deterministic = bool(deterministic)
        self.seed = int(seed) & 0xFFFF
        # The evaluator builds the env with the Frontier goal hint when a file reads it, planned and
        # shown as the files were trained; files that disagree on how cannot share one env.
        settings = [SimpleNamespace(**goal_hint_settings(model)) for model in self.models]
        try:
            shared = env_options(*settings)
        except ValueError as error:
            raise ValueError(f"the files cannot be averaged in one environment: {error}") from None
        self.reads_goal_hint = bool(shared)
        self.goal_hint_from = shared.get("goal_hint_from")
        self.goal_hint_fresh = shared.get("goal_hint_fresh", False)
        self.goal_hint_frontier_only = shared.get("goal_hint_frontier_only", False)
        self.name = "averaged" if len(paths) > 1 else str(paths[0])

    def reset(self, env, mask: torch.Tensor) -> None:
        pass

    def probabilities(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """float32 [B, U, 4]: the mean over files of each agent's action probabilities (masked moves stay 0)."""
        grid, pheromone, hint = observation["grid"], observation.get("pheromone"), observation.get("goal_hint")
        with torch.no_grad():
            total = sum(torch.softmax(model.logits(grid, pheromone, hint).float() / self.temperature, dim=-1)
                        for model in self.models)
        return total / len(self.models)

    def act(self, observation: dict[str, torch.Tensor], env) -> torch.Tensor:
        probabilities = self.probabilities(observation)
        if self.deterministic:
            return probabilities.argmax(dim=-1)
        return inverse_cdf_sample(probabilities, sample_draws(env, self.seed))


def failures(make_policy, seeds: list[int], experiment: str = "piloc", overrides=()) -> tuple[set, int, float]:
    """``(failed, episodes, AS)``: the (eval seed, scenario) pairs a policy fails, the episode count, the mean steps.

    ``make_policy(seed)`` builds the policy for one eval seed (its sampling
    stream); each seed is one run of the evaluator (:func:`piloc.eval.runner.evaluate`).
    """
    config = load_config(experiment, list(overrides))
    failed, episodes, steps = set(), 0, 0
    for seed in seeds:
        played = evaluate(config, make_policy(seed), eval_config(config, seed=seed)).episodes
        failed |= {(seed, k) for k, success in zip(played["scenario"], played["success"]) if not success}
        episodes += len(played["success"])
        steps += sum(played["steps"])
    return failed, episodes, steps / episodes


def overlap(failed_by_file: list[set]) -> dict[int, int]:
    """How many scenarios exactly k of the files failed, for k = 1 .. len(files)."""
    counts = Counter(key for failed in failed_by_file for key in failed)
    by_files = Counter(counts.values())
    return {k: by_files.get(k, 0) for k in range(1, len(failed_by_file) + 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="MAPPO policy files (policy.pt, policy-best.pt or shipped NAME.pt)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3], help="eval seeds (250 scenarios each)")
    parser.add_argument("--greedy", action="store_true", help="the most probable move instead of a sample")
    parser.add_argument("--frontier", action="store_true", help="also play Frontier and compare it pair by pair")
    parser.add_argument("--hint-offset", type=float, default=0.0,
                        help="also play each file with this added to its learned plan-hint weight")
    parser.add_argument("--temperature", type=float, default=1.0,
                        help="also play each file with its logits divided by this (> 0; 1: not at all)")
    parser.add_argument("--experiment", default="piloc")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override, e.g. eval.max_steps=300 (repeatable)")
    args = parser.parse_args()
    if not args.temperature > 0:
        parser.error(f"--temperature must be > 0, got {args.temperature}; for the most probable move give --greedy")
    played = lambda make: failures(make, args.seeds, args.experiment, args.override)  # noqa: E731
    failed_by_file = []
    for path in args.files:
        failed, episodes, steps = played(lambda seed, path=path: CheckpointPolicy(path, args.greedy, seed=seed))
        failed_by_file.append(failed)
        print(f"{path}: {len(failed)} failures in {episodes} ({1 - len(failed) / episodes:.2%}), AS {steps:.2f}", flush=True)
        if args.hint_offset:
            offset = args.hint_offset
            moved_failed, _, moved_steps = played(
                lambda seed, path=path: AveragedPolicy([path], args.greedy, seed, hint_offset=offset))
            print(f"{path} with hint weight {offset:+g}: {len(moved_failed)} failures in {episodes} "
                  f"({1 - len(moved_failed) / episodes:.2%}), AS {moved_steps:.2f}", flush=True)
        if args.temperature != 1.0:
            temperature = args.temperature
            cooled, _, cooled_steps = played(
                lambda seed, path=path: AveragedPolicy([path], args.greedy, seed, temperature=temperature))
            print(f"{path} at temperature {temperature:g}: {len(cooled)} failures in {episodes} "
                  f"({1 - len(cooled) / episodes:.2%}), AS {cooled_steps:.2f}", flush=True)
    if len(args.files) > 1:
        shared = overlap(failed_by_file)
        print("scenarios failed by exactly k files: " + ", ".join(f"k={k}: {n}" for k, n in shared.items()))
        averaged, episodes, steps = played(lambda seed: AveragedPolicy(args.files, args.greedy, seed))
        print(f"averaged ({len(args.files)} files): {len(averaged)} failures in {episodes} "
              f"({1 - len(averaged) / episodes:.2%}), AS {steps:.2f}", flush=True)
    else:
        # The average of one file acts exactly as the file (tested), so it is not played again.
        averaged = failed_by_file[0]
    if args.frontier:
        frontier, _, frontier_steps = played(lambda seed: FrontierBaseline())
        wins, losses = len(frontier - averaged), len(averaged - frontier)
        print(f"Frontier: {len(frontier)} failures in {episodes} ({1 - len(frontier) / episodes:.2%}), "
              f"AS {frontier_steps:.2f}; {'averaged' if len(args.files) > 1 else 'the file'} against Frontier: "
              f"pairs won / lost {wins} / {losses}, "
              f"McNemar p {sign_test(wins, losses):.3f}")


if __name__ == "__main__":
    main()
