# IPPO (paper table 1): PILOC's world and rewards, but each agent's critic reads only
# its own observation (no centralised critic).
defaults:
  - comm: range
  - rewards: paper
  - fallback: none
  - model: egocentric-lean
  - eval: paper
# A short name for run folders and tables.
name: ippo
# One line saying what this variant is.
description: independent PPO (local critic), pheromone + local communication
world:
  # Agents see the pheromone window.
  pheromone_observation: true
train:
  network:
    # The critic reads the agent's own observation only.
    critic_input: local
