# The egocentric actor-critic (piloc.train.egocentric): views centred on the agent,
# any map size, masked moves. The base of the default, egocentric-lean, which adds
# the plan hint and the frontier channel in a cheaper network; docs/how-to/train.md
# says why.
# Which network: egocentric or paper.
model: egocentric
# Refuse moves into the agent's own known obstacles and off the grid.
action_mask: true
# The critic reads the global state around each agent (CTDE).
critic_input: state
# The critic also reads the fraction of targets left and the step count.
critic_scalars: true
