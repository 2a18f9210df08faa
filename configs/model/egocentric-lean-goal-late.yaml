# egocentric-lean-goal with the Frontier planner's move shown only from episode
# step 75 on: before it the actor reads the default's own-map hint (the nearest
# frontier on its own map), so it plays as the default early, where it is faster
# than the planner, and reads the planner late, where the late-frontier fallback
# would take over. Trained with train.imitation_weight=1 (whose labels
# also start at step 75); docs/how-to/train.md measures it.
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
  # Where the hint comes from: the Frontier planner's next move (own-map: nearest frontier).
  plan_hint_source: frontier-goal
  # The first episode step whose observation shows the planner's move (0: every
  # step); the own-map hint stands in before it.
  plan_hint_from: 75
  # Starting weight of the learned hint term in the actor's logits.
  plan_hint_bias: 2.0
  # One more channel in each actor view: where the known map borders the unknown.
  frontier_channel: true
  # Strides of the local view's three convolutions (the other models: 1, 2, 2).
  local_strides: [2, 2, 1]
  # Units each view's encoder maps to (the other models: 256).
  features: 128
