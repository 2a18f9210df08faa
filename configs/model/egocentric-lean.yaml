# The default model: the inputs of egocentric-frontier-hint-bias (the views with a
# frontier channel, the plan hint as an input and a logit bias) through a cheaper
# network: the local view's first convolution has stride 2 (21 -> 11 -> 6 -> 6
# cells) and each view maps to 128 features, not 256. 5.96 MFLOP per agent-sample
# forward against 9.75; docs/how-to/train.md measures it.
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
  # Strides of the local view's three convolutions (the other models: 1, 2, 2).
  local_strides: [2, 2, 1]
  # Units each view's encoder maps to (the other models: 256).
  features: 128
