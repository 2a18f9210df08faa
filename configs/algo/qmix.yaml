# QMIX (piloc.train.qmix): per-agent Q networks on the model's actor torso, mixed
# monotonically by a network conditioned on the global state; replay and targets
# in train.offpolicy, exploration in train.qmix.
algo: qmix
