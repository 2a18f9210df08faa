# Every connected group of the range graph shares one merged map.
name: component
params:
  # Link distance in cells; -1 uses world.comm_range.
  comm_range: -1.0
