# The paper's reward without r_ph, for the variants that remove the pheromone mechanism.
exploration:
  name: exploration
  # Multiplies the term.
  weight: 1.0
  params:
    # r_e = 0.5 per newly revealed passable cell.
    per_cell: 0.5
reexploration:
  name: reexploration
  # Multiplies the term.
  weight: 1.0
  params:
    # r_re = scale * sum over passable cells in view of (1 + v_m / 0.3) + offset ...
    scale: 0.01
    # ... (the paper's "- 1") ...
    offset: -1.0
    # ... or this on a step the agent finds a target.
    found_value: 0.1
collision:
  name: collision
  # Multiplies the term.
  weight: 1.0
  params:
    # Lost per blocked move.
    penalty: 3.0
target_found:
  name: target_found
  # Multiplies the term.
  weight: 1.0
  params:
    # Per target found; 0 keeps the paper's reward.
    bonus: 0.0
