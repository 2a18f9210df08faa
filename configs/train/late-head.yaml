# The second stage of a late-head policy: with model=egocentric-lean-frontier-head and
# train.init_from=FILE (a default-model policy file), teach the late head late
# Frontier's moves by imitation and train nothing else (docs/how-to/train.md).
# Only the late head (out_late, goal_hint_weight) learns; every other weight stays the file's.
trainable: late-head
# The imitation term labels the late samples with the planner's move.
imitation_weight: 1.0
# PPO leaves the imitated samples alone: they learn from imitation only.
imitation_replaces_ppo: true
# Full-length episodes from the first update: the curriculum's short ones have no late steps.
curriculum: false
# Ten times the default rate: a linear head on fixed features, which must become near-deterministic in minutes.
lr: 0.005
# The stage's budget: four minutes after a 56-minute first stage keeps the pair within an hour.
time_limit_minutes: 4.0
# The time limit ends the run, not a step count.
total_env_steps: 100000000
