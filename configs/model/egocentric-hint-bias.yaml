# The plan-hint model (egocentric-hint) whose actor also adds the hint to its
# logits with a learned weight that starts at 2.0, so that training starts from
# "follow the hint about 0.7 of the time". docs/how-to/train.md measures it.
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
