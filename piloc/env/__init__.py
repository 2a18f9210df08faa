"""The environment and its interfaces.

* :class:`PilocEnv` (:mod:`piloc.env.batched`): ``B`` worlds behind a batched torch API.
* :func:`make_env` (:mod:`piloc.env.build`): the one way to build one from an experiment config.
* :class:`~piloc.env.pettingzoo.PilocParallelEnv` (:mod:`piloc.env.pettingzoo`): one world for
  PettingZoo clients.
"""

from piloc.env.batched import AGENT_OBSERVATION_KEYS, OBSERVATION_KEYS, PilocEnv, RewardSum, seeds_for
from piloc.env.build import load_maps, make_env

__all__ = ["PilocEnv", "RewardSum", "OBSERVATION_KEYS", "AGENT_OBSERVATION_KEYS", "seeds_for", "make_env", "load_maps"]
