# SPEC's hybrid decision mechanism: plan on the agent's own map when it is stuck.
name: hybrid
params:
  # Positions looked back over.
  window: 10
  # Stuck when the current cell occurs more often than this in the window.
  max_repeats: 3
  # When a plan ends: "seen" (SPEC) or "explored" (a frontier no longer borders unknown cells).
  goal_done: seen
