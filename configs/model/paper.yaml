# The paper's network (piloc.train.network, paper 4.6): whole 60x60 maps, no action mask.
# Which network: egocentric or paper.
model: paper
# The paper's actor may choose any move, walls included.
action_mask: false
# The critic reads the global state (CTDE).
critic_input: state
# The paper's critic reads maps only.
critic_scalars: false
