# Late Frontier: the policy leads; from step `after` of an episode on, an agent whose
# own map still has a reachable frontier walks to it as the Frontier baseline would
# (docs/how-to/train.md, "Frontier late in the episode").
name: late-frontier
params:
  # Step of the episode from which agents with a frontier left are taken over
  # (75: the fewest failures of 50-200 on 3,072 training-split scenarios).
  after: 75
