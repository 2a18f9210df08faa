"""Where a policy fails: which failed episodes ended with part of the map never seen.

Plays SPEC's evaluation protocol (250 test scenarios per seed) and, for
every failed episode, looks at the team's union map at the end (the global
state's obstacle channel): how many of the map's free cells nobody ever
saw, and whether each target still to find stood in such a cell or in a
seen one (with the time-mark code of that cell: how stale it was), and how
far the map's free space reaches (its diameter, `piloc.maps.difficulty`,
and the share of the split's maps that reach at least as far).

    python scripts/failures.py piloc/policies/piloc-seed2.pt --seeds 0 1 2 3
    python scripts/failures.py frontier --seeds 0 1 2 3
    python scripts/failures.py runs/x/policy-best.pt --greedy --experiment piloc model=egocentric-hint

docs/how-to/train.md ("The plan hint") reports what it found.
"""

import argparse
import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

from piloc.config import load_config  # noqa: E402
from piloc.env.build import load_maps, make_env  # noqa: E402
from piloc.eval.config import draw_scenarios, eval_config  # noqa: E402
from piloc.eval.policies import CheckpointPolicy, FrontierBaseline, env_options  # noqa: E402
from piloc.eval.runner import evaluation_config, play_batch  # noqa: E402
from piloc.maps.difficulty import free_space_diameters  # noqa: E402
from piloc.sim.kernels import CODE_FREE, TARGET_COL, TARGET_FOUND, TARGET_ROW  # noqa: E402


def failures_of(policy, experiment: str, overrides: list[str], seed: int) -> tuple[list[dict], int]:
    """The failed episodes of one evaluation seed, each with what was left unseen at its end, and the episode count."""
    config = load_config(experiment, overrides)
    settings = eval_config(config)
    settings.seed = seed
    config = evaluation_config(config, settings)
    maps = load_maps(config, "eval")
    env = make_env(config, settings.scenarios, split="eval", autoreset=False, maps=maps, **env_options(policy))
    map_ids, env_seeds = draw_scenarios(seed, settings.scenarios, env.sim.n_maps)
    episodes = play_batch(env, policy, map_ids, env_seeds)
    diameters = free_space_diameters(maps.grids)  # int64 [M]
    known = env.observation["state"][:, 0].numpy() == CODE_FREE   # [B, N, N] the team's known free cells
    marks = env.observation["state"][:, 1].numpy()
    targets = env.sim.targets.numpy()
    failed = []
    for b, success in enumerate(episodes["success"]):
        if success:
            continue
        free = maps.grids[map_ids[b]]
        left = [(int(t[TARGET_ROW]), int(t[TARGET_COL])) for t in targets[b] if t[TARGET_FOUND] == 0]
        failed.append({
            "seed": seed, "scenario": b, "map": maps.names[map_ids[b]],
            "targets_found": episodes["targets_found"][b],
            "free_cells": int(free.sum()), "unseen_free_cells": int((free & ~known[b]).sum()),
            "diameter": int(diameters[map_ids[b]]),
            "longest_share": float((diameters >= diameters[map_ids[b]]).mean()),
            "targets_left": ["unseen" if not known[b][r, c] else f"seen, code {int(marks[b][r, c])}" for r, c in left],
        })
    return failed, len(episodes["success"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", help="a policy file, or 'frontier'")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--greedy", action="store_true", help="greedy actions instead of sampled ones")
    parser.add_argument("--experiment", nargs="+", default=["piloc"], metavar="NAME_OR_OVERRIDE",
                        help="experiment config, then overrides (default: piloc)")
    args = parser.parse_args()
    experiment, overrides = args.experiment[0], args.experiment[1:]
    rows, episodes = [], 0
    for seed in args.seeds:
        if args.policy == "frontier":
            policy = FrontierBaseline()
        else:
            policy = CheckpointPolicy(args.policy, deterministic=args.greedy, seed=seed)
        failed, played = failures_of(policy, experiment, overrides, seed)
        episodes += played
        for row in failed:
            rows.append(row)
            print(f"seed {row['seed']} scenario {row['scenario']} {row['map']}: {row['targets_found']} targets found, "
                  f"{row['unseen_free_cells']} of {row['free_cells']} free cells never seen, "
                  f"diameter {row['diameter']} (longest {row['longest_share']:.0%}), "
                  f"left: {', '.join(row['targets_left'])}")
    unseen = sum(row["unseen_free_cells"] > 0 for row in rows)
    left = [where for row in rows for where in row["targets_left"]]
    print(f"\n{len(rows)} failures in {episodes} episodes; {unseen} of them ended with free cells never seen; "
          f"of the {len(left)} targets left, {sum(w == 'unseen' for w in left)} stood in never-seen cells; "
          f"{sum(row['longest_share'] <= 0.2 for row in rows)} on the longest fifth of maps")


if __name__ == "__main__":
    main()
