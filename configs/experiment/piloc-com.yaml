# PILOC-com: the pheromone mechanism without communication (paper figure 6).
defaults:
  - comm: none
  - rewards: paper
  - fallback: none
  - model: egocentric-lean
  - eval: paper
# A short name for run folders and tables.
name: piloc-com
# One line saying what this variant is.
description: pheromone, no communication
world:
  # Agents see the pheromone window.
  pheromone_observation: true
