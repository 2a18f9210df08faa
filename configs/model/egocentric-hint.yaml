# The egocentric actor-critic with the plan hint (piloc.train.plan_hint): the actor
# also reads the first move of a shortest path on its own map to its nearest
# frontier (or its stalest cell once none is left). docs/how-to/train.md measures it.
# Which network: egocentric or paper.
model: egocentric
# Refuse moves into the agent's own known obstacles and off the grid.
action_mask: true
# The critic reads the global state around each agent (CTDE).
critic_input: state
# The critic also reads the fraction of targets left and the step count.
critic_scalars: true
egocentric:
  # Four more actor inputs: the one-hot first move towards the plan's goal.
  plan_hint: true
