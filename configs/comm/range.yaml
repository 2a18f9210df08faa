# The paper's local communication: single hop between agents within range.
name: range
params:
  # Link distance in cells; -1 uses world.comm_range.
  comm_range: -1.0
