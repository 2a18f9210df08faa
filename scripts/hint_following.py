"""How closely a hint-reading policy follows its plan hint: the probability it gives the hint's move, early and late.

Plays chosen scenarios of SPEC's evaluation protocol (sampled actions, the
evaluator's draws, so the episodes are the ones `piloc eval` counts) and,
per episode, averages over agents and steps the actor's probability of the
move the plan hint (``piloc.train.plan_hint``) points to, before step 60 and
from step 60 on, beside whether the episode succeeded:

    python scripts/hint_following.py piloc/policies/piloc.pt --seed 0 --scenarios 23 116 235 0 1 2

docs/how-to/train.md ("Three files averaged") reports what it measured.
"""

import argparse
import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import torch  # noqa: E402

from piloc.config import load_config  # noqa: E402
from piloc.env.build import load_maps, make_env  # noqa: E402
from piloc.eval.config import draw_scenarios, eval_config  # noqa: E402
from piloc.eval.policies import CheckpointPolicy, env_options  # noqa: E402
from piloc.eval.runner import evaluation_config  # noqa: E402

#: Steps before this are the episode's early phase.
LATE_FROM = 60


def hint_following(path: str, seed: int, scenarios: list[int], experiment: str = "piloc",
                   overrides=()) -> list[dict]:
    """Per scenario: steps played, success, and the mean probability of the hint's move before and from LATE_FROM.

    ``scenarios`` index the draw of eval seed ``seed``; ``overrides`` are
    config overrides (``eval.max_steps=80``). ``late`` is None for an episode
    that ended before step LATE_FROM.
    """
    config = load_config(experiment, list(overrides))
    settings = eval_config(config)
    settings.seed = seed
    config = evaluation_config(config, settings)
    policy = CheckpointPolicy(path, seed=seed)
    model = policy.loaded.model
    env = make_env(config, len(scenarios), split="eval", autoreset=False, maps=load_maps(config, "eval"),
                   **env_options(policy))
    map_ids, env_seeds = draw_scenarios(seed, settings.scenarios, env.sim.n_maps)
    if not getattr(model, "uses_hint", False):
        raise ValueError(f"{path}: its model reads no plan hint (an egocentric model with plan_hint=true does)")
    observation = env.reset(seed=[int(env_seeds[i]) for i in scenarios], map_ids=map_ids[scenarios])
    policy.reset(env, torch.ones(len(scenarios), dtype=torch.uint8))
    running = torch.ones(len(scenarios), dtype=torch.bool)
    sums = torch.zeros(len(scenarios), 2, dtype=torch.float64)   # [B, early/late] summed hint probability
    counts = torch.zeros(len(scenarios), 2, dtype=torch.float64)
    success = [False] * len(scenarios)
    step = 0
    while bool(running.any()):
        inputs = model.prepare(observation["grid"], observation.get("pheromone"), goal_hint=observation.get("goal_hint"))
        with torch.no_grad():
            probabilities = torch.softmax(model.logits_of(inputs), dim=-1)       # [B, U, 4]
        on_hint = (probabilities * inputs["hint"]).sum(dim=-1).mean(dim=-1)    # [B]; zero where no hint
        phase = int(step >= LATE_FROM)
        sums[:, phase] += torch.where(running, on_hint.double(), 0.0)
        counts[:, phase] += running.double()
        observation, _, terminated, truncated, info = env.step(policy.act(observation, env))
        final = info.get("final")
        if final is not None:
            for slot, b in enumerate(final["env_ids"].tolist()):
                if running[b]:
                    success[b] = int(final["targets_found"][slot]) == env.config.n_targets
        running &= ~(terminated | truncated)
        step += 1
    means = (sums / counts.clamp(min=1)).tolist()
    return [{"scenario": s, "steps": int(counts[b].sum()), "success": success[b],
             "early": means[b][0], "late": means[b][1] if counts[b, 1] > 0 else None}
            for b, s in enumerate(scenarios)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("file", help="a policy file whose model reads the plan hint")
    parser.add_argument("--seed", type=int, default=0, help="eval seed (the scenario draw)")
    parser.add_argument("--scenarios", type=int, nargs="+", required=True, help="scenario indices of the draw")
    args = parser.parse_args()
    for row in hint_following(args.file, args.seed, args.scenarios):
        late = "-" if row["late"] is None else f"{row['late']:.2f}"
        print(f"scenario {row['scenario']}: {'solved' if row['success'] else 'failed'} in {row['steps']} steps, "
              f"p(hint move) before step {LATE_FROM} {row['early']:.2f}, from it {late}")


if __name__ == "__main__":
    main()
