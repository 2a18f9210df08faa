# PILOC: pheromone inverse guidance and local communication (the paper's full method).
defaults:
  - comm: range
  - rewards: paper
  - fallback: none
  - model: egocentric-lean
  - eval: paper
# A short name for run folders and tables.
name: piloc
# One line saying what this variant is.
description: pheromone + local communication
world:
  # Agents see the pheromone window.
  pheromone_observation: true
