# SPEC's evaluation protocol (paper 5.1-5.2); every number is a setting.
# Scenarios drawn from the test split.
scenarios: 250
# Fixes which maps and environment seeds the scenarios use.
seed: 0
# Agents per scenario.
n_agents: 2
# Moving targets per scenario.
n_targets: 6
# Step limit; an episode that has not found every target by then fails.
max_steps: 250
# Map split evaluated on.
split: test
# Hybrid decision mechanism at test time: none, hybrid, or null for the experiment's fallback.
fallback: null
# Width of the reported confidence intervals.
confidence: 0.95
# Bootstrap resamples for the step variance's interval.
bootstrap_samples: 2000
# Checkpoint policies sample their actions (the paper's actor); true takes the argmax.
deterministic: false
