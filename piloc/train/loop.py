"""What every trainer's loop shares: seeding, the training env, the run's progress in a checkpoint.

MAPPO (:mod:`piloc.train.mappo`) and the off-policy trainers
(:mod:`piloc.train.offpolicy`) differ in what they learn from, not in how a
run starts, resumes and records where it stands. These helpers are that
common part, so that a resumed run of either trainer restores the same
things the same way:

* the generators (:func:`seed_everything`; their states go through
  :func:`piloc.train.checkpoints.capture_rng`);
* the batched env with its curriculum (:func:`start_env`);
* the run's progress: update, curriculum, env state, generators, best
  validation, wall time, configs (:func:`progress_state` writes it into a
  checkpoint, :func:`restore_progress` reads it back).
"""

from __future__ import annotations

import copy
import dataclasses
import random
from pathlib import Path

import numpy as np
import torch

from piloc.sim.config import WorldConfig
from piloc.train.checkpoints import capture_rng, restore_rng, save_verified
from piloc.train.config import TrainConfig
from piloc.train.policy import policy_file
from piloc.train.validation import ValidationResult


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python's, numpy's and torch's global generators; returns the trainer's own ``sampler`` (seed + 1)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed + 1)


def start_env(cfg: TrainConfig, world: WorldConfig, env_factory, curriculum):
    """The training env: ``env_factory(world copy, train.num_envs)``, its step limit set by ``curriculum``.

    MAPPO takes any ``world.backend``; the off-policy trainers' replay
    buffers read the simulator's tensors on the CPU, so they refuse a GPU one.

    The env gets its own copy of the world config, because the curriculum
    rewrites its ``max_steps``.

    Raises:
        ValueError: when the factory made another number of environments.
    """
    from piloc.sim.backend import require_cpu_backend, require_torch_backend

    if cfg.algo != "mappo":
        require_cpu_backend(world.backend, f"train.algo={cfg.algo}")
    require_torch_backend(world.backend, "the trainer")
    env = env_factory(copy.deepcopy(world), cfg.num_envs)
    if env.batch_size != cfg.num_envs:
        raise ValueError(f"env_factory made {env.batch_size} environments, train.num_envs={cfg.num_envs}")
    env.config.max_steps = curriculum.limit if cfg.curriculum else world.max_steps
    return env


@dataclasses.dataclass
class Progress:
    """Where a run stands when its loop starts: fresh, or as a checkpoint left it."""

    update: int = 0
    best_validation: ValidationResult | None = None
    #: Seconds earlier processes of this run spent (wall time counts across resumes).
    wall_before: float = 0.0
    #: What the NaN guard tells the user to fall back on.
    last_good: str = "no checkpoint was written yet"


def restore_progress(checkpoint: dict | None, checkpoint_path: Path, curriculum, env,
                     sampler: torch.Generator) -> Progress:
    """Restore the curriculum, the env and the generators from a verified ``checkpoint``; ``None`` starts fresh."""
    if checkpoint is None:
        return Progress()
    curriculum.load_state_dict(checkpoint["curriculum"])
    env.load_state_dict(checkpoint["env"])
    restore_rng(checkpoint["rng"], sampler)
    best = checkpoint.get("best_validation")
    update = int(checkpoint["update"])
    return Progress(update=update, best_validation=None if best is None else ValidationResult(**best),
                    wall_before=float(checkpoint.get("wall_time", 0.0)),
                    last_good=last_good_checkpoint(checkpoint_path, update))


def progress_state(update: int, env_steps: int, curriculum, env, sampler: torch.Generator,
                   best_validation: ValidationResult | None, wall_time: float, cfg: TrainConfig,
                   world: WorldConfig) -> dict:
    """The checkpoint entries every trainer writes (a trainer adds its networks and optimisers)."""
    return {
        "update": update, "env_steps": env_steps,
        "curriculum": curriculum.state_dict(), "env": env.state_dict(), "rng": capture_rng(sampler),
        "best_validation": None if best_validation is None else best_validation.to_dict(),
        "wall_time": wall_time,
        "train_config": dataclasses.asdict(cfg), "world_config": dataclasses.asdict(world),
    }


def last_good_checkpoint(path: Path, update: int) -> str:
    """The NaN guard's pointer to a checkpoint that verified (only such a file is called good)."""
    return f"the last good checkpoint is {path} (update {update})"


def save_best_policy(model, network_info: dict, validation: ValidationResult, update: int, path: Path) -> None:
    """Write the policy file of a new best validation, recording the validation and its update."""
    info = dict(network_info, validation=validation.to_dict(), update=update)
    save_verified(policy_file(model, info), path, "policy")


def progress_bar(enabled: bool, total: int, initial: int):
    """A tqdm bar over updates, or ``None`` when ``train.progress`` is off."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="update", dynamic_ncols=True)
