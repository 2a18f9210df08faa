# The hint-bias model (egocentric-hint-bias) whose actor views also carry a frontier
# channel (known-free cells beside unknown ones, kept at full strength in the coarse
# view's blocks); the default on 2026-12-19 before egocentric-lean, its cheaper
# network. docs/how-to/train.md measures it.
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
  # Starting weight of the learned hint term in the actor's logits.
  plan_hint_bias: 2.0
  # One more channel in each actor view: where the known map borders the unknown.
  frontier_channel: true
