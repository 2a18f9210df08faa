# A run of a few seconds, for smoke tests and trying the pipeline.
# Environment steps in all (agent-steps = this times agents).
total_env_steps: 2048
# Environments stepped together.
num_envs: 8
# Steps per environment between updates.
rollout_length: 16
# Updates between checkpoints.
checkpoint_every: 4
# No progress bar in logs.
progress: false
