"""The models ``train.network.model`` names, built from an observation's shapes or a saved file's record.

Both models share one interface, which the trainer, the evaluator's
checkpoint policy and the benchmarks use:

* ``prepare(grid, pheromone, state, scalars) -> dict`` of tensors with the
  environment-sample axis first (cut once per sample; the trainer stores them);
* ``logits_of(inputs) -> float32 [E, U, 4]`` (refused moves masked when
  ``action_mask`` is on), ``value_of(inputs) -> float32 [E, U]``;
* ``logits(grid, pheromone)`` and ``value(grid, pheromone, state, scalars)``
  on raw observations;
* ``actor`` and ``critic`` submodules (each with its own optimiser group and
  gradient clip), and ``critic.reads_state`` / ``reads_state``;
* ``window``: the pheromone window side the model reads, or None.
"""

from __future__ import annotations

import dataclasses

from torch import nn

from piloc.train.config import NetworkConfig


def build_model(network: NetworkConfig, observation: dict, pheromone_scale: float) -> nn.Module:
    """The model ``network.model`` names, sized for a batched observation dict (``grid`` [B, U, 3, N, N])."""
    return model_from_info(model_info(network, observation, pheromone_scale))


def model_info(network: NetworkConfig, observation: dict, pheromone_scale: float) -> dict:
    """What a ``policy.pt`` records to rebuild the model: shapes and the network settings."""
    pheromone = observation.get("pheromone")
    return {"grid_shape": tuple(observation["grid"].shape[-3:]),
            "window": None if pheromone is None else int(pheromone.shape[-1]),
            "pheromone_scale": float(pheromone_scale), "config": dataclasses.asdict(network.validate())}


def model_from_info(info: dict) -> nn.Module:
    """Rebuild an (untrained) model from :func:`model_info`'s record, also the flat records of piloc 0.1."""
    network = NetworkConfig.from_dict(info["config"]).validate()
    if network.model == "egocentric":
        from piloc.train.egocentric import EgocentricActorCritic

        return EgocentricActorCritic(info["window"], info["pheromone_scale"], network)
    from piloc.train.network import ActorCritic

    return ActorCritic(tuple(info["grid_shape"]), info["window"], info["pheromone_scale"], network)
