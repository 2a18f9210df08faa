"""What a policy earns per step before and after each target is found: the reward of an episode's phases.

Plays a policy on the protocol's scenarios (by default from the train
split, so nothing is tuned on the test split) and groups every agent-step
by how many targets its team had found before the step. For each group it
prints the agent-steps, the mean reward per agent-step under the
experiment's reward, and the mean discounted reward still to come in the
episode (``--gamma``, the trainer's 0.99 by default).

Why it matters: SPEC's reward pays for revealing and refreshing cells, not
for finding targets, and finding the last target ends the episode. Once
all but one target are found, every step the team keeps searching still
pays; the one that finds the last target stops the pay.

    python scripts/phase_rewards.py piloc/policies/piloc.pt
    python scripts/phase_rewards.py piloc/policies/piloc.pt --scenarios 256 --seed 5 --split test

docs/how-to/train.md ("The last target ends the pay") reports what it found.
"""

import argparse
import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import torch  # noqa: E402

from piloc.config import load_config  # noqa: E402
from piloc.env.build import make_env  # noqa: E402
from piloc.eval.config import draw_scenarios  # noqa: E402
from piloc.eval.policies import CheckpointPolicy, FrontierBaseline  # noqa: E402


def phase_rewards(policy, experiment: str, overrides: list[str], scenarios: int, seed: int, split: str,
                  gamma: float) -> dict[int, dict[str, float]]:
    """Per number of targets found before a step: agent-steps, mean reward and mean discounted reward to come.

    Returns:
        ``{found: {"agent_steps": int, "reward": float, "to_come": float}}``.
    """
    config = load_config(experiment, overrides)
    env = make_env(config, scenarios, split=split, autoreset=False)
    map_ids, env_seeds = draw_scenarios(seed, scenarios, env.sim.n_maps)
    observation = env.reset(seed=[int(s) for s in env_seeds], map_ids=map_ids)
    policy.reset(env, torch.ones(scenarios, dtype=torch.uint8))
    running = torch.ones(scenarios, dtype=torch.bool)
    found_before, rewards, alive = [], [], []  # per step: int [B], float32 [B, U], bool [B]
    while bool(running.any()):
        found_before.append(env.sim.targets_found.clone())
        observation, reward, terminated, truncated, _ = env.step(policy.act(observation, env))
        rewards.append(reward.clone())
        alive.append(running.clone())
        running &= ~(terminated | truncated)
    # Discounted reward to come, from the last step back (zero after an episode ends).
    to_come = torch.zeros_like(rewards[0])
    groups: dict[int, dict[str, float]] = {}
    for found, reward, live in zip(reversed(found_before), reversed(rewards), reversed(alive)):
        to_come = torch.where(live[:, None], reward + gamma * to_come, torch.zeros_like(to_come))
        for k in found[live].unique().tolist():
            rows = live & (found == k)
            group = groups.setdefault(int(k), {"agent_steps": 0, "reward": 0.0, "to_come": 0.0})
            group["agent_steps"] += int(rows.sum()) * reward.shape[1]
            group["reward"] += float(reward[rows].sum())
            group["to_come"] += float(to_come[rows].sum())
    for group in groups.values():
        group["reward"] /= group["agent_steps"]
        group["to_come"] /= group["agent_steps"]
    return dict(sorted(groups.items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", help="a policy file, or 'frontier'")
    parser.add_argument("--scenarios", type=int, default=250)
    parser.add_argument("--seed", type=int, default=0, help="scenario draw seed (default 0)")
    parser.add_argument("--split", choices=("train", "test"), default="train")
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--experiment", nargs="+", default=["piloc"], metavar="NAME_OR_OVERRIDE",
                        help="experiment config, then overrides (default: piloc; its reward is the one paid)")
    args = parser.parse_args()
    if args.scenarios < 1 or not 0.0 < args.gamma <= 1.0:
        parser.error("--scenarios must be at least 1 and --gamma in (0, 1]")
    policy = FrontierBaseline() if args.policy == "frontier" else CheckpointPolicy(args.policy, seed=args.seed)
    groups = phase_rewards(policy, args.experiment[0], args.experiment[1:], args.scenarios, args.seed, args.split,
                           args.gamma)
    print("| targets found before the step | agent-steps | reward per agent-step | discounted reward to come |")
    print("|---|---|---|---|")
    for found, group in groups.items():
        print(f"| {found} | {group['agent_steps']:,} | {group['reward']:.3f} | {group['to_come']:.2f} |")


if __name__ == "__main__":
    main()
