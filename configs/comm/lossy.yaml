# Range links that drop with a seeded probability each step.
name: lossy
params:
  # Link distance in cells; -1 uses world.comm_range.
  comm_range: -1.0
  # Probability that a link in range carries nothing this step.
  drop_probability: 0.2
  # Mixed into the drop draws, so sweeps can vary the loss pattern.
  seed: 0
