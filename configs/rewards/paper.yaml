# SPEC's reward, r = r_e + r_re + r_co + r_ph (paper eq. 6-9); each entry is a plugin.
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
pheromone:
  name: pheromone
  # Multiplies the term.
  weight: 1.0
  params:
    # r_ph = alpha (I' - I) / I' + beta (I' - I): alpha weighs the relative change ...
    alpha: 0.1
    # ... and beta the absolute change.
    beta: 0.1
target_found:
  name: target_found
  # Multiplies the term.
  weight: 1.0
  params:
    # Per target found; 0 keeps the paper's reward.
    bonus: 0.0
