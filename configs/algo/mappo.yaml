# MAPPO (piloc.train.mappo): the paper's trainer, the default.
algo: mappo
