"""MAPPO for PILOC: one shared actor, one shared critic, on the batched env (paper 4.7, 5.1).

Read top to bottom: the fixed parts (value normaliser, curriculum, GAE,
losses, checkpoints, logging) come first, each under a banner; ``train``
at the end is the loop itself: roll out, compute advantages, update, log,
checkpoint.

Shapes: ``T`` rollout steps, ``B`` environments, ``U`` agents. The rollout
keeps observations as the env gives them (uint8 maps), so a rollout of
32 steps x 64 environments of 2 agents on 60x60 maps holds about 75 MB;
the network converts each minibatch to float on the fly.

A run folder holds ``config.yaml`` (the resolved train and world config),
``metrics.csv`` (one row per logged update; the ``seconds_*`` and
``share_*`` timings count this process only), ``tb/`` (TensorBoard, the
same scalars), ``checkpoint.pt`` (everything needed to resume) and
``policy.pt`` (the network alone, for ``piloc.train.policy.load_policy``),
both the latest, written atomically, plus ``checkpoint-previous.pt`` (the
one before) and ``policy-best.pt`` (the best by validation). Every ``.pt``
file carries a checksum and is verified on load (:mod:`piloc.train.checkpoints`).

Multi-agent conventions:

* Every agent's sample counts once in the losses (the 1/(BN) of eq. 16-17).
* A minibatch holds whole environment steps (all U agents of one env at one
  time), so the critic's global-state convs run once per state.
* "Episode return" (progress bar, metrics, curriculum) is the team return:
  the sum over agents of the episode's rewards.
* Truncated episodes (the step limit) bootstrap: the critic's value of the
  final observation, times gamma, is added to the last reward. Terminated
  episodes (all targets found) do not.

Resuming is exact: a checkpoint holds the weights, the optimiser, the value
normaliser, the curriculum, every random generator and the full state of
every environment (the simulator's tensors), so N updates in one go and
N/2 + N/2 with a restart in between give identical weights (with the
same train.torch_threads: thread counts change float summation order).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf
from torch import nn

from piloc.env.batched import OBSERVATION_KEYS
from piloc.sim.config import WorldConfig
from piloc.train.checkpoints import (
    PREVIOUS_CHECKPOINT_NAME,
    load_verified,
    recovery_advice,
    save_checkpoint,
    save_verified,
)
from piloc.train.config import TrainConfig
from piloc.train.device import exact_float32, moved, on_cpu, torch_device
from piloc.train.egocentric import critic_scalars
from piloc.train.failure_replay import FailureReplay
from piloc.train.imitation import NO_LABEL, hint_weight_log_probs, imitation_loss, teacher_labels
from piloc.train.loop import (
    last_good_checkpoint,
    progress_bar,
    progress_state,
    restore_progress,
    save_best_policy,
    seed_everything,
    start_env,
)
from piloc.train.models import build_model, model_info
from piloc.train.optim import adam, clip_grad_norm
from piloc.train.policy import policy_file
from piloc.train.validation import ModelPolicy, Validator
from piloc.train.warm_start import freeze_all_but_late_head, init_from_file

CHECKPOINT_NAME = "checkpoint.pt"
POLICY_NAME = "policy.pt"
BEST_POLICY_NAME = "policy-best.pt"
CONFIG_NAME = "config.yaml"
METRICS_NAME = "metrics.csv"
# Config keys that may differ between a run and its resumption.
RESUMABLE_CHANGES = {"total_env_steps", "checkpoint_every", "log_every", "progress", "torch_threads",
                     "stop_at_curriculum_end", "validate_every", "time_limit_minutes", "device"}


#: World keys a resume may change (where the simulator runs; results do not depend on it).
RESUMABLE_WORLD_CHANGES = {"backend"}

#: About how many environment samples one critic pass of the rollout's values takes. Acting
#: needs only the actor, so the critic values all T steps after the rollout, a few steps
#: at a time: alone, its convolutions cost about 30% less per sample at 512 samples than
#: at 64; in training that is a few percent of the rollout's forward time
#: (docs/explanation/performance.md, "Values after the rollout").
VALUE_BATCH = 512


def rollout_values(model, storage: dict[str, torch.Tensor], batch: int = VALUE_BATCH) -> torch.Tensor:
    """The critic's values float32 [T, B, U] (normaliser units) of a rollout's stored inputs.

    ``storage`` maps each prepared input to its [T, B, ...] tensor; the critic
    runs on about ``batch`` environment samples (whole steps) at a time.
    """
    steps, envs = next(iter(storage.values())).shape[:2]
    per_pass = max(1, batch // envs)
    parts = []
    for start in range(0, steps, per_pass):
        stored = {key: value[start:start + per_pass].flatten(0, 1) for key, value in storage.items()}
        value = model.value_of(stored)
        parts.append(value.reshape(-1, envs, value.shape[-1]))
    return torch.cat(parts)


class TrainingDiverged(FloatingPointError):
    """A loss or gradient became NaN or infinite; the run stopped."""


# ============================================================ value normaliser
class ValueNorm:
    """Running mean and variance of the value targets (MAPPO's ValueNorm, without PopArt).

    The critic predicts ``(return - mean) / std``; the statistics are
    exponential moving averages of the batch mean and mean square, debiased
    like Adam's moments. Disabled, it is the identity.
    """

    def __init__(self, beta: float, enabled: bool = True, epsilon: float = 1e-5):
        self.beta, self.enabled, self.epsilon = beta, enabled, epsilon
        self.running_mean = self.running_mean_sq = self.debiasing = 0.0

    def update(self, values: torch.Tensor) -> None:
        if not self.enabled:
            return
        values = values.double()
        b = self.beta
        self.running_mean = b * self.running_mean + (1 - b) * values.mean().item()
        self.running_mean_sq = b * self.running_mean_sq + (1 - b) * values.square().mean().item()
        self.debiasing = b * self.debiasing + (1 - b)

    def mean_std(self) -> tuple[float, float]:
        if not self.enabled or self.debiasing == 0.0:
            return 0.0, 1.0
        d = max(self.debiasing, self.epsilon)
        mean = self.running_mean / d
        var = max(self.running_mean_sq / d - mean * mean, 1e-2)
        return mean, math.sqrt(var)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.mean_std()
        return (x - mean) / std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.mean_std()
        return x * std + mean

    def state_dict(self) -> dict:
        return {"running_mean": self.running_mean, "running_mean_sq": self.running_mean_sq,
                "debiasing": self.debiasing}

    def load_state_dict(self, state: dict) -> None:
        self.running_mean, self.running_mean_sq = state["running_mean"], state["running_mean_sq"]
        self.debiasing = state["debiasing"]


# ============================================================ curriculum (paper 5.1)
@dataclasses.dataclass
class Curriculum:
    """The episode step limit: starts at ``start``, grows by ``increment`` when the best
    episode return has not improved for ``patience`` consecutive episodes, up to ``maximum``.
    ``reset_best`` forgets the best return at each growth."""

    start: int = 10
    increment: int = 10
    maximum: int = 260
    patience: int = 200
    reset_best: bool = False
    limit: int = 0
    best_return: float = -math.inf
    since_best: int = 0

    def __post_init__(self):
        self.limit = self.limit or self.start

    def observe(self, episode_return: float) -> bool:
        """Count one finished episode (its team return); True when the limit grew."""
        if episode_return > self.best_return:
            self.best_return, self.since_best = float(episode_return), 0
            return False
        self.since_best += 1
        if self.since_best >= self.patience and self.limit < self.maximum:
            self.limit = min(self.limit + self.increment, self.maximum)
            self.since_best = 0
            if self.reset_best:
                self.best_return = -math.inf
            return True
        return False

    @property
    def finished(self) -> bool:
        """At the largest limit, and ``patience`` episodes there without a new best."""
        return self.limit >= self.maximum and self.since_best >= self.patience

    def state_dict(self) -> dict:
        return dataclasses.asdict(self)

    def load_state_dict(self, state: dict) -> None:
        for key, value in state.items():
            setattr(self, key, value)


# ============================================================ advantages (eq. 14, GAE)
def compute_gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, next_value: torch.Tensor,
                gamma: float, gae_lambda: float) -> torch.Tensor:
    """Generalised advantage estimates.

    Args:
        rewards, values: float [T, ...]: reward after step t and V(s_t).
        dones: [T, ...] broadcastable to rewards: 1 where the episode ended
            with step t (no bootstrapping across it; truncated episodes carry
            their bootstrap inside ``rewards``).
        next_value: [...] V of the observation after the last step.
    Returns:
        advantages float [T, ...]. With ``gae_lambda = 1`` and no episode end,
        ``A_t = r_t + gamma r_{t+1} + ... + gamma^{T-1-t} r_{T-1} + gamma^{T-t} V(s_T) - V(s_t)``,
        the paper's eq. 14.
    """
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(next_value)
    following = next_value
    for t in reversed(range(rewards.shape[0])):
        carry = 1.0 - dones[t].to(rewards.dtype)
        delta = rewards[t] + gamma * following * carry - values[t]
        running = delta + gamma * gae_lambda * carry * running
        advantages[t] = running
        following = values[t]
    return advantages


# ============================================================ losses (eq. 16, 17)
def policy_loss(new_logprob: torch.Tensor, old_logprob: torch.Tensor, advantages: torch.Tensor,
                clip: float, kept: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Clipped surrogate (eq. 16), negated for minimisation; returns (loss, ratio).

    ``kept`` (bool, the samples' shape) averages over those samples only
    (train.imitation_replaces_ppo); None averages over all.
    """
    ratio = torch.exp(new_logprob - old_logprob)
    surrogate = torch.minimum(ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages)
    return -_mean_over(surrogate, kept), ratio


def actor_clip_groups(model: nn.Module, cfg: TrainConfig) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
    """The actor's parameters clipped to ``max_grad_norm`` together, and a second group clipped on its own.

    One norm over a layer trained by another loss would let that loss shrink
    PPO's step on every other layer. So the late head
    (``plan_hint_late_head``: ``out_late`` and ``goal_hint_weight``) is clipped
    on its own, and with ``imitation_teaches=hint-weight`` the planner-hint
    weight is left unclipped (it is one scalar).
    """
    actor = model.actor
    late = actor.late_head_parameters() if hasattr(actor, "late_head_parameters") else []
    if late:
        late_ids = {id(parameter) for parameter in late}
        return [p for p in actor.parameters() if id(p) not in late_ids], late
    if cfg.imitation_teaches == "hint-weight":
        return [p for p in actor.parameters() if p is not actor.goal_hint_weight], []
    return list(actor.parameters()), []


def _mean_over(values: torch.Tensor, kept: torch.Tensor | None) -> torch.Tensor:
    """The mean of ``values`` over the ``kept`` entries (all when None; 0 when none is kept)."""
    if kept is None:
        return values.mean()
    return torch.where(kept, values, torch.zeros_like(values)).sum() / kept.sum().clamp(min=1)


def value_loss(new_value: torch.Tensor, old_value: torch.Tensor, target: torch.Tensor,
               value_clip: float) -> torch.Tensor:
    """Clipped value loss (eq. 17); all three in the normaliser's units. ``value_clip=0``: plain MSE."""
    unclipped = (new_value - target).square()
    if value_clip <= 0:
        return unclipped.mean()
    clipped = old_value + (new_value - old_value).clamp(-value_clip, value_clip)
    return torch.maximum(unclipped, (clipped - target).square()).mean()


# ============================================================ environment state (exact resume)
def env_state_dict(env) -> dict:
    """``env.state_dict()``: every per-environment tensor of the env, its simulator and its planner."""
    return env.state_dict()


def load_env_state_dict(env, state: dict) -> None:
    """Restore :func:`env_state_dict` in place (views of the tensors stay valid)."""
    env.load_state_dict(state)


# ============================================================ run folder and logging
def run_config_yaml(train_cfg: TrainConfig, world_cfg: WorldConfig) -> str:
    """The resolved config of a run, as written to ``config.yaml``."""
    return OmegaConf.to_yaml(OmegaConf.create({"train": OmegaConf.structured(train_cfg),
                                               "world": OmegaConf.structured(world_cfg)}))


def _check_resumable(run_dir: Path, train_cfg: TrainConfig, world_cfg: WorldConfig) -> None:
    saved = OmegaConf.load(run_dir / CONFIG_NAME)
    now = OmegaConf.create(run_config_yaml(train_cfg, world_cfg))
    changed = []
    defaults = {"train": dataclasses.asdict(TrainConfig()), "world": dataclasses.asdict(WorldConfig())}
    for section in ("train", "world"):
        old, new = OmegaConf.to_container(saved[section]), OmegaConf.to_container(now[section])
        for key in sorted(set(old) | set(new)):
            # A key newer than the run's config.yaml ran at its default there.
            before = old[key] if key in old else defaults[section].get(key)
            if before != new.get(key) and not (section == "train" and key in RESUMABLE_CHANGES) \
                    and not (section == "world" and key in RESUMABLE_WORLD_CHANGES):
                changed.append(f"{section}.{key}: {before!r} -> {new.get(key)!r}")
    if changed:
        raise ValueError(
            f"cannot resume {run_dir}: the config differs from its config.yaml in {'; '.join(changed)}. "
            f"Only train.{{{', '.join(sorted(RESUMABLE_CHANGES))}}} may change on resume."
        )


#: Experiment sections a resume keeps: they make the environment trained in and the
#: validation played, so a change would splice two different runs into one curve.
#: The rest may change: ``name`` and ``description`` are labels, ``plugins`` is a record.
KEPT_ON_RESUME = ("maps", "comm", "rewards", "fallback", "eval")


def _dotted(node, prefix: str) -> dict:
    """``{"section.key.sub": value}`` for every leaf of a plain nested dict (an empty dict has none)."""
    if not isinstance(node, dict):
        return {prefix: node}
    leaves = {}
    for key, value in node.items():
        leaves.update(_dotted(value, f"{prefix}.{key}"))
    return leaves


_ABSENT = object()


def _shown(leaves: dict, key: str) -> str:
    return repr(leaves[key]) if key in leaves else "(absent)"


def experiment_changes(saved_path: Path, experiment) -> list[str]:
    """``"section.key: before -> now"`` for each setting of :data:`KEPT_ON_RESUME` that differs.

    Both sides are read as a build reads them: the saved ``config.yaml`` through
    :func:`piloc.config.load_config`, both through :func:`piloc.config.resolve_plugins`,
    so a key newer than the run's file (a new map option, a new plugin parameter)
    counts at the default it ran at, and a plugin's filled-in defaults are no change.
    """
    from piloc.config import load_config, resolve_plugins

    before, now = (OmegaConf.to_container(resolve_plugins(config), resolve=True)
                   for config in (load_config(str(saved_path)), experiment))
    changed = []
    for section in KEPT_ON_RESUME:
        old, new = _dotted(before.get(section, {}), section), _dotted(now.get(section, {}), section)
        changed += [f"{key}: {_shown(old, key)} -> {_shown(new, key)}" for key in sorted(set(old) | set(new))
                    if old.get(key, _ABSENT) != new.get(key, _ABSENT)]
    return changed


def check_experiment_resumable(run_dir: Path, experiment) -> None:
    """Raise ValueError when ``experiment`` differs from ``run_dir``'s ``config.yaml`` in a kept section.

    A run folder from before experiments were recorded (its ``config.yaml`` holds
    only train and world) has nothing to compare and passes.
    """
    saved = Path(run_dir) / CONFIG_NAME
    if "comm" not in OmegaConf.load(saved):
        return
    changed = experiment_changes(saved, experiment)
    if changed:
        raise ValueError(
            f"cannot resume {run_dir}: the experiment differs from its config.yaml in {'; '.join(changed)}. "
            f"A resumed run keeps its {', '.join(KEPT_ON_RESUME)} sections; "
            f"only train.{{{', '.join(sorted(RESUMABLE_CHANGES))}}} may change on resume."
        )


METRIC_FIELDS = (
    "update", "env_steps", "agent_steps", "wall_time", "agent_steps_per_s",
    "episodes", "episode_return", "episode_length", "success_rate", "targets_found",
    "curriculum_limit", "best_return",
    "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance",
    "grad_norm_actor", "grad_norm_critic", "lr", "value_mean", "value_std",
    "val_success_rate", "val_average_steps", "val_targets_found", "best_val_success_rate", "best_val_average_steps",
    "share_simulator", "share_rollout_forward", "share_update",
    "seconds_simulator", "seconds_rollout_forward", "seconds_update", "seconds_validation",
    # train.failure_replay's counts since the run started (blank with replay off).
    "replay_kept", "replay_started", "replay_solved", "replay_waiting",
    # train.imitation_weight's term (piloc.train.imitation; blank with it off).
    "imitation_loss", "imitation_share", "imitation_agreement",
)


class RunLog:
    """metrics.csv rows and TensorBoard scalars, one per logged update."""

    def __init__(self, run_dir: Path, resume_after: int | None, fields: tuple[str, ...] = METRIC_FIELDS):
        from torch.utils.tensorboard import SummaryWriter

        self.fields = fields
        self.path = run_dir / METRICS_NAME
        if resume_after is not None and self.path.exists():
            # Rows written after the checkpoint are redone by the resumed run.
            with open(self.path, newline="") as handle:
                rows = [row for row in csv.DictReader(handle) if int(row["update"]) <= resume_after]
        else:
            rows = []
        with open(self.path, "w", newline="") as handle:
            writer = csv.DictWriter(handle, self.fields)
            writer.writeheader()
            writer.writerows(rows)
        purge = None if resume_after is None else resume_after + 1
        self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=purge)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as handle:
            csv.DictWriter(handle, self.fields).writerow(
                {key: ("" if isinstance(value, float) and math.isnan(value) else value) for key, value in row.items()})
        for key, value in row.items():
            if key != "update" and isinstance(value, (int, float)) and not math.isnan(value):
                self.writer.add_scalar(key, value, row["update"])
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def keep_freed_memory() -> None:
    """Let glibc reuse freed large blocks instead of returning them to the OS.

    By default every allocation over 32 MB (a minibatch's float maps) is a
    fresh mmap whose pages fault in one by one: about a fifth of the update's
    time. Raising the mmap and trim thresholds keeps such blocks in the heap
    for the next minibatch. A no-op where glibc is not the C library.
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 1 << 30)
        libc.mallopt(m_trim_threshold, 1 << 30)
    except (OSError, AttributeError):
        pass


def default_env_factory(world_cfg: WorldConfig, batch_size: int):
    """The ``piloc`` experiment's environment (dungeon train split) with ``world_cfg``'s world."""
    from piloc.config import load_config
    from piloc.env.build import make_env

    return make_env(load_config("piloc"), batch_size, split="train", world=world_cfg)


def default_validation_env_factory(world_cfg: WorldConfig, batch_size: int):
    """:func:`default_env_factory` with environments that freeze at their episode's end."""
    from piloc.config import load_config
    from piloc.env.build import make_env

    return make_env(load_config("piloc"), batch_size, split="train", world=world_cfg, autoreset=False)


def cpu_has_amx() -> bool:
    """Whether this CPU has AMX bfloat16 tiles (``amx_bf16`` in /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo") as handle:
            return any(line.startswith("flags") and " amx_bf16" in line for line in handle)
    except OSError:
        return False


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """``train.precision`` with "auto" decided for this machine and ``train.device``.

    On the CPU: "bfloat16" with AMX, else "float32". On a GPU: "bfloat16"
    where torch says the GPU supports it (NVIDIA Ampere and later), else "float32".
    """
    if precision != "auto":
        return precision
    if device == "cuda":
        # Native bfloat16 only: emulated on older GPUs it is slower than float32.
        return "bfloat16" if torch.cuda.is_bf16_supported(including_emulation=False) else "float32"
    return "bfloat16" if cpu_has_amx() else "float32"


def autocast_for(precision: str, device: str = "cpu"):
    """A factory of the forward passes' autocast context for a resolved ``train.precision`` on ``device``."""
    enabled = precision == "bfloat16"

    def context():
        return torch.autocast(device, dtype=torch.bfloat16, enabled=enabled)

    return context


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def sample_actions(logits: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Categorical samples int64 [E, U] and their log-probabilities from logits [E, U, 4].

    The draw runs where ``generator`` is (the CPU): logits on another device
    come over first, so one seed gives one stream on every device. Both
    results are on the generator's device.
    """
    log_probs = F.log_softmax(logits.to(generator.device), dim=-1)
    flat = torch.multinomial(log_probs.exp().reshape(-1, logits.shape[-1]), 1, generator=generator)
    actions = flat.reshape(logits.shape[:-1])
    return actions, log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1)


def _check_finite(update: int, where: str, values: dict, checkpoint: str) -> None:
    values = {name: float(value.detach()) if isinstance(value, torch.Tensor) else float(value)
              for name, value in values.items()}
    bad = {name: value for name, value in values.items() if not math.isfinite(value)}
    if bad:
        listing = ", ".join(f"{name}={value}" for name, value in bad.items())
        raise TrainingDiverged(
            f"training diverged in update {update} ({where}): {listing}. The run stopped; "
            f"{checkpoint}. Lower train.lr / train.critic_lr, check the rewards for NaN or huge values, "
            "then resume or restart."
        )


# ============================================================ training
def train(train_cfg: TrainConfig, world_cfg: WorldConfig, run_dir, resume: bool = False,
          env_factory: Callable | None = None, on_update: Callable[[int, dict], None] | None = None,
          experiment=None, validation_env_factory: Callable | None = None) -> dict:
    """Train with ``train_cfg.algo`` (MAPPO here, QMIX or MASAC in :mod:`piloc.train.offpolicy`); write config.yaml, metrics.csv, TensorBoard logs and checkpoints to ``run_dir``.

    Args:
        train_cfg, world_cfg: settings (the curriculum overrides ``max_steps``).
        run_dir: the run folder; created if missing. A folder that already
            holds a checkpoint needs ``resume=True``.
        resume: continue from ``run_dir``'s checkpoint.
        env_factory: ``(world_cfg, batch_size) -> PilocEnv``; default: the
            dungeon train split.
        validation_env_factory: ``(world_cfg, batch_size) -> PilocEnv`` on the
            train split, for validation (:mod:`piloc.train.validation`),
            preferably with ``autoreset=False``; default: ``env_factory``
            when one is given, else the dungeon train split.
        on_update: called as ``on_update(update, metrics_row)`` after each
            update's checkpoint; an exception there ends the run.
        experiment: the experiment config the run came from, if any; it is
            written to ``config.yaml`` whole, so a resume rebuilds the same plugins.
    Returns:
        the last metrics row.
    Raises:
        TrainingDiverged when a loss or gradient is NaN/inf (the last good
        checkpoint stays in place).
    """
    cfg = copy.deepcopy(train_cfg).validate()
    world = copy.deepcopy(world_cfg).validate()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoint_path = run_dir / CHECKPOINT_NAME
    previous_path = run_dir / PREVIOUS_CHECKPOINT_NAME
    if resume:
        if not checkpoint_path.exists():
            raise FileNotFoundError(f"cannot resume: {checkpoint_path} does not exist"
                                    f"{recovery_advice(checkpoint_path, ('checkpoint',))}")
        _check_resumable(run_dir, cfg, world)
        if experiment is not None:
            check_experiment_resumable(run_dir, experiment)
    elif checkpoint_path.exists() or previous_path.exists():
        held = CHECKPOINT_NAME if checkpoint_path.exists() else PREVIOUS_CHECKPOINT_NAME
        raise FileExistsError(f"{run_dir} already holds a run ({held}); resume it or pick another run_dir")
    # A run started from an experiment config records all of it (plugins, rewards, eval), so
    # resuming rebuilds the same environment; its train and world sections are the ones used here.
    resolved = run_config_yaml(cfg, world)
    if experiment is not None:
        from piloc.config import resolve_plugins

        # The record says which plugin (distribution, version) and which options each choice used.
        experiment = resolve_plugins(OmegaConf.merge(experiment, OmegaConf.create(resolved)))
        resolved = OmegaConf.to_yaml(experiment, resolve=True)
    (run_dir / CONFIG_NAME).write_text(resolved)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    keep_freed_memory()
    try:
        if validation_env_factory is None:
            # A caller's own env_factory (its maps, its plugins) serves validation too.
            validation_env_factory = env_factory or default_validation_env_factory
        loop = _train
        if cfg.algo != "mappo":
            from piloc.train.offpolicy import train_offpolicy as loop
        return loop(cfg, world, run_dir, resume, env_factory, _with_observers(on_update, run_dir, experiment),
                    validation_env_factory)
    finally:
        torch.set_num_threads(threads_before)


def _with_observers(on_update, run_dir: Path, experiment):
    """``on_update`` extended with the ``on_training_log`` of every plugin observer (``piloc_observers``)."""
    from piloc.contract.api import PluginError, TrainContext
    from piloc.contract.manager import call_each

    context = TrainContext(run_dir=str(run_dir), config=experiment)
    observers = [(plugin, observer) for plugin, found in call_each("piloc_observers", context=context)
                 for observer in (found or []) if hasattr(observer, "on_training_log")]
    if not observers:
        return on_update

    def tell_all(update: int, row: dict) -> None:
        if on_update is not None:
            on_update(update, row)
        for plugin, observer in observers:
            try:
                observer.on_training_log(update, dict(row))
            except Exception as error:  # noqa: BLE001 - re-raised naming the plugin
                raise PluginError(f"observer from plugin {plugin!r} raised in on_training_log(): {error}") from error

    return tell_all


def _train(cfg: TrainConfig, world: WorldConfig, run_dir: Path, resume: bool, env_factory, on_update,
           validation_env_factory) -> dict:
    """The training loop of :func:`train`, after the run folder is checked."""
    checkpoint_path = run_dir / CHECKPOINT_NAME

    sampler = seed_everything(cfg.seed)  # actions and minibatch order

    # ---------------------------------------------------------------- env, network, optimiser
    curriculum = Curriculum(cfg.curriculum_start, cfg.curriculum_increment, cfg.curriculum_max,
                            cfg.curriculum_patience, cfg.curriculum_reset_best)
    device = torch_device(cfg.device, "train.device")
    env = start_env(cfg, world, env_factory or default_env_factory, curriculum)
    obs = env.reset(seed=cfg.seed)
    B, U = env.batch_size, env.n_agents
    model = build_model(cfg.network, obs, world.pheromone_max).to(device)
    checkpoint = load_verified(checkpoint_path, ("checkpoint",)) if resume else None
    if checkpoint is None and cfg.init_from:
        # A second stage: start from a trained file's weights (a resume has its own).
        started = init_from_file(model, cfg.init_from)
        print(f"train.init_from={cfg.init_from}: " + ", ".join(f"{len(names)} {kind}"
                                                               for kind, names in started.items()), flush=True)
    if cfg.trainable == "late-head":
        # Frozen weights get no gradient, so Adam leaves them where init_from put them.
        freeze_all_but_late_head(model)
    precision = resolve_precision(cfg.precision, device.type)
    if checkpoint is not None and cfg.precision == "auto":
        # Resume exactly: keep the arithmetic the run started with, wherever it resumes.
        precision = checkpoint["network"].get("precision", precision)
    autocast = autocast_for(precision, device.type)
    # GPU work is queued: the timers wait for it, so each share counts its own part.
    synchronize = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    optimizer = adam([
        {"params": model.actor.parameters(), "lr": cfg.lr},
        {"params": model.critic.parameters(), "lr": cfg.critic_lr},
    ], eps=cfg.adam_eps)
    value_norm = ValueNorm(cfg.value_norm_beta, cfg.value_norm)
    clipped_actor, clipped_late = actor_clip_groups(model, cfg)
    if checkpoint is not None:
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        value_norm.load_state_dict(checkpoint["value_norm"])
    progress = restore_progress(checkpoint, checkpoint_path, curriculum, env, sampler)
    replay = None
    if cfg.failure_replay:
        replay = FailureReplay(cfg.failure_replay, cfg.failure_replay_times, cfg.failure_replay_capacity,
                               cfg.seed, B)
        if checkpoint is not None:  # _check_resumable saw that the run had replay on
            replay.load_state_dict(checkpoint["failure_replay"])
    update = start_update = progress.update
    best_validation, last_good, wall_before = progress.best_validation, progress.last_good, progress.wall_before
    network_info = dict(model_info(cfg.network, obs, world.pheromone_max), precision=precision)
    validator = None
    if cfg.validate_every:
        validation_world = copy.deepcopy(world)
        validator = Validator(validation_env_factory(validation_world, cfg.validation_scenarios),
                              cfg.validation_scenarios, cfg.validation_seed, world.max_steps)
        validation_policy = ModelPolicy(model, cfg.seed + 2, autocast)

    # ---------------------------------------------------------------- rollout storage
    # The network's prepared inputs (its prepare(): egocentric views or patches): cut
    # once per step for the rollout's forward pass and read by every epoch.
    T = cfg.rollout_length
    keys = [key for key in OBSERVATION_KEYS if key in obs]

    G = world.n_targets

    def network_inputs(source, found, steps):
        """Prepared inputs of an observation whose episodes have found ``found`` targets in ``steps`` steps.

        Cut where the simulator's tensors are, then moved to the network's device.
        """
        return moved(model.prepare(source["grid"], source.get("pheromone"), source.get("state"),
                                   critic_scalars(found, steps, G, world.max_steps), source.get("goal_hint")), device)

    def live_inputs():
        return network_inputs(obs, env.sim.targets_found, env.sim.step_count)

    def stored_dtype(key: str, value: torch.Tensor) -> torch.dtype:
        # Under bfloat16 autocast the views feed convolutions, which round them to bfloat16
        # anyway: storing them rounded halves the update's memory traffic and gives the
        # update the very inputs the rollout's forward pass used.
        if precision == "bfloat16" and value.dtype == torch.float32 and value.dim() >= 4:
            return torch.bfloat16
        return value.dtype

    storage = {key: torch.zeros((T, *value.shape), dtype=stored_dtype(key, value), device=device)
               for key, value in live_inputs().items()}
    # Actions and their log-probabilities stay where they are sampled (the CPU); the
    # update moves each minibatch's share. Values, rewards and dones live with the network.
    actions = torch.zeros((T, B, U), dtype=torch.int64)
    logprobs = torch.zeros((T, B, U))
    imitating = cfg.imitation_weight > 0
    # The late-frontier moves to imitate (piloc.train.imitation), -1 where none.
    labels = torch.zeros((T, B, U), dtype=torch.int64) if imitating else None
    values, rewards = (torch.zeros((T, B, U), device=device) for _ in range(2))
    dones = torch.zeros((T, B), device=device)

    log = RunLog(run_dir, start_update if resume else None)
    total_updates = cfg.total_updates
    bar = progress_bar(cfg.progress, total_updates, start_update)
    recent_returns, recent_success = deque(maxlen=100), deque(maxlen=100)
    window = {"returns": [], "lengths": [], "success": [], "targets": []}
    timers = {"simulator": 0.0, "rollout_forward": 0.0, "update": 0.0}
    validation_seconds = 0.0
    wall_start, row = time.perf_counter(), {}
    restore_tf32 = exact_float32(device, precision)

    try:
        while update < total_updates:
            update += 1
            if cfg.anneal_lr:
                fraction = 1.0 - (update - 1) / total_updates
                optimizer.param_groups[0]["lr"] = fraction * cfg.lr
                optimizer.param_groups[1]["lr"] = fraction * cfg.critic_lr
            model.eval()
            # The term starts at its update (train.imitation_from_update); before it
            # nothing is labelled, so those updates are plain MAPPO.
            imitating_now = imitating and update >= cfg.imitation_from_update

            # ============================================================ rollout
            for t in range(T):
                tick = time.perf_counter()
                inputs = live_inputs()
                for key, value in inputs.items():
                    storage[key][t].copy_(value)
                if imitating_now:
                    labels[t] = teacher_labels(env, cfg.imitation_after)
                with torch.no_grad(), autocast():
                    step_actions, step_logprob = sample_actions(model.logits_of(inputs), sampler)
                actions[t], logprobs[t] = step_actions, step_logprob
                synchronize()
                tock = time.perf_counter()
                obs, reward, terminated, truncated, info = env.step(step_actions)
                timers["simulator"] += time.perf_counter() - tock
                timers["rollout_forward"] += tock - tick
                rewards[t] = reward.to(device)
                dones[t] = (terminated | truncated).float().to(device)
                final = info.get("final")
                if final is not None:
                    ids = final["env_ids"]
                    cut = truncated[ids]
                    if bool(cut.any()):
                        # Bootstrap truncated episodes with V(final observation).
                        tick = time.perf_counter()
                        last = {key: final["observation"][key][cut] for key in keys}
                        last_inputs = network_inputs(last, final["targets_found"][cut], final["episode_length"][cut])
                        with torch.no_grad(), autocast():
                            tail = value_norm.denormalize(model.value_of(last_inputs))
                        rewards[t, ids[cut].to(device)] += cfg.gamma * tail
                        synchronize()
                        timers["rollout_forward"] += time.perf_counter() - tick
                    team_returns = final["episode_return"].sum(dim=1).tolist()
                    success = terminated[ids].tolist()
                    window["returns"] += team_returns
                    window["lengths"] += final["episode_length"].tolist()
                    window["success"] += success
                    window["targets"] += final["targets_found"].tolist()
                    recent_returns.extend(team_returns)
                    recent_success.extend(success)
                    if cfg.curriculum:
                        before = curriculum.limit
                        for episode_return in team_returns:
                            curriculum.observe(episode_return)
                        env.config.max_steps = curriculum.limit
                        if bar is not None and curriculum.limit != before:
                            bar.write(f"update {update}: episode step limit {before} -> {curriculum.limit} "
                                      f"(best team return {curriculum.best_return:.2f})")
                    if replay is not None:
                        # Replays start once episodes run as long as they ever will in training.
                        full_length = not cfg.curriculum or curriculum.limit >= cfg.curriculum_max
                        replay.after_step(env, final, G, collecting=full_length)

            # ============================================================ values
            tick = time.perf_counter()
            with torch.no_grad(), autocast():
                values.copy_(value_norm.denormalize(rollout_values(model, storage)))
            synchronize()
            timers["rollout_forward"] += time.perf_counter() - tick

            # ============================================================ advantages
            tick = time.perf_counter()
            with torch.no_grad(), autocast():
                next_value = value_norm.denormalize(model.value_of(live_inputs()))
            advantages = compute_gae(rewards, values, dones[:, :, None], next_value, cfg.gamma, cfg.gae_lambda)
            returns = advantages + values
            value_norm.update(returns)
            if cfg.normalize_advantages:
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

            # ============================================================ update
            model.train()
            n_samples = T * B
            flat = {key: value.reshape(n_samples, *value.shape[2:]) for key, value in storage.items()}
            flat_actions = actions.reshape(n_samples, U).to(device)
            flat_logprobs = logprobs.reshape(n_samples, U).to(device)
            flat_advantages = advantages.reshape(n_samples, U)
            flat_targets = value_norm.normalize(returns).reshape(n_samples, U)
            flat_old_values = value_norm.normalize(values).reshape(n_samples, U)
            flat_labels = labels.reshape(n_samples, U).to(device) if imitating_now else None
            stats = {"policy_loss": [], "value_loss": [], "entropy": [], "approx_kl": [], "clip_fraction": [],
                     "grad_norm_actor": [], "grad_norm_critic": []}
            if imitating:
                stats.update(imitation_loss=[], imitation_share=[], imitation_agreement=[])
            for epoch in range(cfg.epochs):
                order = torch.randperm(n_samples, generator=sampler)
                for batch in order.tensor_split(cfg.minibatches):
                    batch = batch.to(device)
                    # index_select copies whole rows: about twice as fast as value[batch] here.
                    inputs = {key: value.index_select(0, batch) for key, value in flat.items()}
                    with autocast():
                        logits, new_values = model.logits_of(inputs), model.value_of(inputs)
                    # Masked moves have probability 0: they add nothing to the entropy and
                    # are never the taken action, so they never enter the ratio.
                    log_probs = F.log_softmax(logits.float(), dim=-1)
                    new_logprob = log_probs.gather(-1, flat_actions[batch].unsqueeze(-1)).squeeze(-1)
                    # train.imitation_replaces_ppo: the imitated samples learn from the imitation term alone.
                    ppo_samples = flat_labels[batch] == NO_LABEL if imitating_now and cfg.imitation_replaces_ppo \
                        else None
                    entropy = _mean_over(-(log_probs.exp() * log_probs).sum(-1), ppo_samples)
                    pg_loss, ratio = policy_loss(new_logprob, flat_logprobs[batch], flat_advantages[batch], cfg.clip,
                                                 ppo_samples)
                    v_loss = value_loss(new_values.float(), flat_old_values[batch],
                                        flat_targets[batch], cfg.value_clip)
                    loss = pg_loss - cfg.entropy_coef * entropy + cfg.value_coef * v_loss
                    if imitating_now:
                        imitated = log_probs if cfg.imitation_teaches == "policy" else \
                            hint_weight_log_probs(model, inputs, logits)
                        imitation, imitation_stats = imitation_loss(imitated, flat_labels[batch])
                        loss = loss + cfg.imitation_weight * imitation
                        for key, value in imitation_stats.items():
                            if not math.isnan(value):  # a minibatch with no late samples says nothing
                                stats[key].append(value)
                    _check_finite(update, f"epoch {epoch + 1}", {"policy_loss": pg_loss, "value_loss": v_loss,
                                                                  "entropy": entropy}, last_good)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    norm_actor = clip_grad_norm(clipped_actor, cfg.max_grad_norm)
                    if clipped_late:
                        clip_grad_norm(clipped_late, cfg.max_grad_norm)
                    norm_critic = clip_grad_norm(model.critic.parameters(), cfg.max_grad_norm)
                    _check_finite(update, f"epoch {epoch + 1} gradients",
                                  {"grad_norm_actor": norm_actor, "grad_norm_critic": norm_critic}, last_good)
                    optimizer.step()
                    with torch.no_grad():
                        log_ratio = new_logprob - flat_logprobs[batch]
                        stats["approx_kl"].append(((ratio - 1) - log_ratio).mean().item())
                        stats["clip_fraction"].append(((ratio - 1.0).abs() > cfg.clip).float().mean().item())
                    for key, value in (("policy_loss", pg_loss), ("value_loss", v_loss), ("entropy", entropy),
                                       ("grad_norm_actor", norm_actor), ("grad_norm_critic", norm_critic)):
                        stats[key].append(float(value.detach()) if isinstance(value, torch.Tensor) else float(value))
            bad = [name for name, p in model.named_parameters() if not bool(torch.isfinite(p).all())]
            if bad:
                _check_finite(update, "after the optimiser step", {f"weights of {bad[0]}": math.nan}, last_good)
            synchronize()
            timers["update"] += time.perf_counter() - tick

            # ============================================================ validation
            out_of_time = bool(cfg.time_limit_minutes) and \
                wall_before + time.perf_counter() - wall_start >= 60.0 * cfg.time_limit_minutes
            validation = None
            last = update == total_updates or out_of_time
            if validator is not None and (update % cfg.validate_every == 0 or last):
                validation = validator.run(validation_policy)
                validation_seconds += validation.seconds
                if validation.better_than(best_validation):
                    best_validation = validation
                    save_best_policy(model, network_info, validation, update, run_dir / BEST_POLICY_NAME)
                if bar is not None:
                    bar.write(f"update {update}: validation SR {validation.success_rate:.3f}, "
                              f"AS {validation.average_steps:.1f} (best SR {best_validation.success_rate:.3f}, "
                              f"AS {best_validation.average_steps:.1f})")

            # ============================================================ log
            env_steps = update * cfg.steps_per_update
            if update % cfg.log_every == 0 or update == total_updates or validation is not None:
                run_time = time.perf_counter() - wall_start
                done_steps = (update - start_update) * cfg.steps_per_update * U
                busy = sum(timers.values()) or 1.0
                flat_values, flat_returns = values.flatten(), returns.flatten()
                variance = flat_returns.var().item()
                mean, std = value_norm.mean_std()
                row = {
                    "update": update, "env_steps": env_steps, "agent_steps": env_steps * U,
                    "wall_time": round(wall_before + run_time, 3),
                    "agent_steps_per_s": done_steps / max(run_time, 1e-9),
                    "episodes": len(window["returns"]), "episode_return": _mean(window["returns"]),
                    "episode_length": _mean(window["lengths"]), "success_rate": _mean(window["success"]),
                    "targets_found": _mean(window["targets"]), "curriculum_limit": env.config.max_steps,
                    "best_return": curriculum.best_return if math.isfinite(curriculum.best_return) else math.nan,
                    **{key: _mean(value) for key, value in stats.items()},
                    "explained_variance": (1.0 - (flat_returns - flat_values).var().item() / variance)
                    if variance > 0 else math.nan,
                    "lr": optimizer.param_groups[0]["lr"], "value_mean": mean, "value_std": std,
                    "val_success_rate": validation.success_rate if validation else math.nan,
                    "val_average_steps": validation.average_steps if validation else math.nan,
                    "val_targets_found": validation.targets_found if validation else math.nan,
                    "best_val_success_rate": best_validation.success_rate if best_validation else math.nan,
                    "best_val_average_steps": best_validation.average_steps if best_validation else math.nan,
                    **{f"share_{key}": value / busy for key, value in timers.items()},
                    **{f"seconds_{key}": value for key, value in timers.items()},
                    "seconds_validation": validation_seconds,
                    **(replay.metrics() if replay is not None else {}),
                }
                log.write(row)
                window = {key: [] for key in window}
                if bar is not None:
                    bar.set_postfix({"steps/s": f"{row['agent_steps_per_s']:.0f}",
                                     "return": f"{_mean(recent_returns):.1f}",
                                     "success": f"{_mean(recent_success):.2f}",
                                     "limit": env.config.max_steps}, refresh=False)

            # ============================================================ checkpoint
            finished = cfg.curriculum and cfg.stop_at_curriculum_end and curriculum.finished
            if out_of_time and bar is not None:
                bar.write(f"update {update}: train.time_limit_minutes={cfg.time_limit_minutes} reached; stopping")
            finished = finished or out_of_time
            if update % cfg.checkpoint_every == 0 or update == total_updates or finished:
                # CPU tensors (the same tensors on the CPU), so the file loads on any machine.
                save_checkpoint(on_cpu({
                    **progress_state(update, env_steps, curriculum, env, sampler, best_validation,
                                     wall_before + time.perf_counter() - wall_start, cfg, world),
                    "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "value_norm": value_norm.state_dict(), "network": network_info,
                    **({"failure_replay": replay.state_dict()} if replay is not None else {}),
                }), checkpoint_path)
                # The update it was saved at, as policy-best.pt records it: what "trained for" reads.
                save_verified(policy_file(model, dict(network_info, update=update)), run_dir / POLICY_NAME, "policy")
                last_good = last_good_checkpoint(checkpoint_path, update)
            if bar is not None:
                bar.update(1)
            if on_update is not None:
                on_update(update, row)
            if finished:
                break
    finally:
        restore_tf32()
        if bar is not None:
            bar.close()
        log.close()
    return row
