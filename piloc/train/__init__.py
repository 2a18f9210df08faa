"""MAPPO training of the PILOC actor-critic: config, network, trainer, benchmark, command line."""
