# PILOC-com-ph: neither pheromone nor communication (paper figure 6).
defaults:
  - comm: none
  - rewards: paper-no-pheromone
  - fallback: none
  - model: egocentric-lean
  - eval: paper
# A short name for run folders and tables.
name: piloc-com-ph
# One line saying what this variant is.
description: no pheromone, no communication
world:
  # No pheromone window in the observation (and no pheromone reward above).
  pheromone_observation: false
