# MASAC (piloc.train.masac): discrete soft actor-critic with per-agent twin critics
# that read the global state; replay and targets in train.offpolicy, the entropy
# temperature in train.masac.
algo: masac
