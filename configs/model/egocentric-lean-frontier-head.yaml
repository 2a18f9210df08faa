# egocentric-lean-goal-head, and the planner's move is shown only to agents whose
# goal is a frontier: exactly the agents the late-frontier fallback takes over.
# Late in an episode an agent with no reachable frontier left reads the own-map
# hint and plays with the early play's layers (trained by PPO), as it would under
# that fallback, instead of following the planner's walk to its stalest cell.
# Trained with train.imitation_weight=1 train.imitation_replaces_ppo=true every
# sample the late head plays is labelled, so the late head learns from imitation
# alone. docs/how-to/train.md measures it.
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
  # One more actor input, 1 where the hint is the planner's move, and a second
  # learned hint weight for it.
  plan_hint_flag: true
  # The planner forgets its goals until the hint is shown, and chooses them then.
  plan_hint_fresh: true
  # The steps shown the planner's move have their own output layer (stop-gradient).
  plan_hint_late_head: true
  # Show the planner's move only where its goal is a frontier, not a stale cell.
  plan_hint_frontier_only: true
  # Starting weight of both learned hint terms in the actor's logits.
  plan_hint_bias: 2.0
  # One more channel in each actor view: where the known map borders the unknown.
  frontier_channel: true
  # Strides of the local view's three convolutions (the other models: 1, 2, 2).
  local_strides: [2, 2, 1]
  # Units each view's encoder maps to (the other models: 256).
  features: 128
