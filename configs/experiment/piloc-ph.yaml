# PILOC-ph: local communication without the pheromone mechanism (paper figure 6).
defaults:
  - comm: range
  - rewards: paper-no-pheromone
  - fallback: none
  - model: egocentric-lean
  - eval: paper
# A short name for run folders and tables.
name: piloc-ph
# One line saying what this variant is.
description: local communication, no pheromone
world:
  # No pheromone window in the observation (and no pheromone reward above).
  pheromone_observation: false
