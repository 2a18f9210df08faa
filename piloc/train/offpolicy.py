"""The off-policy trainers' loop (``algo=qmix``, ``algo=masac``): act, store, replay, learn.

One loop serves both; the algorithm is a *learner* (:class:`~piloc.train.qmix.QmixLearner`,
:class:`~piloc.train.masac.MasacLearner`) with ``act``, ``learn``,
``state_dict`` and ``load_state_dict``. Everything around it is MAPPO's
run machinery (:mod:`piloc.train.mappo`): the run folder with
``config.yaml``, ``metrics.csv`` and TensorBoard, the curriculum, validation
with ``policy-best.pt``, the time limit, atomic checkpoints, NaN stops and
exact resume.

An *update* is one rollout of ``train.rollout_length`` steps of the
``train.num_envs`` environments, each step stored in the replay buffer
(:mod:`piloc.train.replay`), followed by ``train.offpolicy.gradient_steps``
gradient steps on ``train.offpolicy.batch_size`` transitions each (none
until the buffer holds ``learning_starts`` rows). Budgets, logging,
validation and checkpoint intervals count updates as MAPPO's do, so the two
kinds of run compare at equal agent-steps.

The checkpoint holds the replay buffer (its rows and its sampler's state):
it is what makes resume exact, and its size is the buffer's (``replay_gb``
in ``metrics.csv``). Both learners' episodes end as SPEC says; truncated
steps are never replayed (:mod:`piloc.train.replay`).
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from contextlib import nullcontext
from pathlib import Path

import torch

from piloc.sim.config import WorldConfig
from piloc.train.checkpoints import (
    load_verified,
    save_checkpoint,
    save_verified,
)
from piloc.train.config import TrainConfig
from piloc.train.loop import (
    last_good_checkpoint,
    progress_bar,
    progress_state,
    restore_progress,
    save_best_policy,
    seed_everything,
    start_env,
)
from piloc.train.mappo import (
    BEST_POLICY_NAME,
    CHECKPOINT_NAME,
    POLICY_NAME,
    Curriculum,
    RunLog,
    _check_finite,
    _mean,
    default_env_factory,
)
from piloc.train.models import build_model, model_info
from piloc.train.policy import policy_file
from piloc.train.replay import ReplayBuffer
from piloc.train.validation import ModelPolicy, Validator

METRIC_FIELDS = (
    "update", "env_steps", "agent_steps", "wall_time", "agent_steps_per_s", "samples_per_s",
    "episodes", "episode_return", "episode_length", "success_rate", "targets_found",
    "curriculum_limit", "best_return",
    "loss", "actor_loss", "q_total", "entropy", "alpha", "epsilon", "grad_norm", "grad_norm_actor", "lr",
    "replay_rows", "replay_gb",
    "val_success_rate", "val_average_steps", "val_targets_found", "best_val_success_rate", "best_val_average_steps",
    "share_simulator", "share_rollout_forward", "share_update",
    "seconds_simulator", "seconds_rollout_forward", "seconds_update", "seconds_validation",
)


def build_learner(cfg: TrainConfig, model, n_agents: int, n_targets: int, max_steps: int, grid_side: int):
    """The learner ``cfg.algo`` names, around ``model``."""
    if cfg.algo == "qmix":
        from piloc.train.qmix import QmixLearner

        return QmixLearner(model, cfg, n_agents, n_targets, max_steps, grid_side)
    if cfg.algo == "masac":
        from piloc.train.masac import MasacLearner

        return MasacLearner(model, cfg, n_agents, n_targets, max_steps, grid_side)
    raise ValueError(f"train.algo={cfg.algo!r} is not an off-policy trainer; choose qmix or masac")


class GreedyPolicy(ModelPolicy):
    """Validation with the argmax move (QMIX's outputs are values, not probabilities)."""

    name = "training Q network"

    def act(self, observation, env) -> torch.Tensor:
        with torch.no_grad(), self.autocast():
            return self.model.logits(observation["grid"], observation.get("pheromone"),
                                     observation.get("goal_hint")).argmax(dim=-1)


def train_offpolicy(cfg: TrainConfig, world: WorldConfig, run_dir: Path, resume: bool, env_factory, on_update,
                    validation_env_factory) -> dict:
    """The loop of the module doc; called by :func:`piloc.train.mappo.train` after the run folder is checked."""
    checkpoint_path = run_dir / CHECKPOINT_NAME
    sampler = seed_everything(cfg.seed)  # exploration and action sampling

    curriculum = Curriculum(cfg.curriculum_start, cfg.curriculum_increment, cfg.curriculum_max,
                            cfg.curriculum_patience, cfg.curriculum_reset_best)
    env = start_env(cfg, world, env_factory or default_env_factory, curriculum)
    if env.planner is not None:
        # A planner replaces some moves inside env.step; the replay would store the policy's
        # moves as if they had been taken, and QMIX would bootstrap on values of refused ones.
        raise ValueError(f"algo={cfg.algo} trains without a fallback planner: set fallback=none "
                         "(the planner is for evaluation: piloc eval --fallback hybrid)")
    obs = env.reset(seed=cfg.seed)
    U = env.n_agents
    model = build_model(cfg.network, obs, world.pheromone_max)
    learner = build_learner(cfg, model, U, world.n_targets, world.max_steps, int(obs["grid"].shape[-1]))
    buffer = ReplayBuffer(cfg.offpolicy.replay_capacity, obs, seed=cfg.seed + 3)
    # float32 only: the off-policy losses compare targets and estimates of two networks,
    # and the replay, not the network, sets their pace (docs/how-to/train.md).
    network_info = dict(model_info(cfg.network, obs, world.pheromone_max), precision="float32", algo=cfg.algo)

    checkpoint = load_verified(checkpoint_path, ("checkpoint",)) if resume else None
    if checkpoint is not None:
        learner.load_state_dict(checkpoint["learner"])
        buffer.load_state_dict(checkpoint["replay"])
    progress = restore_progress(checkpoint, checkpoint_path, curriculum, env, sampler)
    update = start_update = progress.update
    best_validation, last_good, wall_before = progress.best_validation, progress.last_good, progress.wall_before
    validator = None
    if cfg.validate_every:
        validator = Validator(validation_env_factory(copy.deepcopy(world), cfg.validation_scenarios),
                              cfg.validation_scenarios, cfg.validation_seed, world.max_steps)
        policy_class = GreedyPolicy if learner.deterministic else ModelPolicy
        validation_policy = policy_class(model, cfg.seed + 2, nullcontext)

    log = RunLog(run_dir, start_update if resume else None, METRIC_FIELDS)
    total_updates, T = cfg.total_updates, cfg.rollout_length
    bar = progress_bar(cfg.progress, total_updates, start_update)
    recent_returns = deque(maxlen=100)
    window = {"returns": [], "lengths": [], "success": [], "targets": []}
    timers = {"simulator": 0.0, "rollout_forward": 0.0, "update": 0.0}
    validation_seconds, samples_trained = 0.0, 0
    wall_start, row = time.perf_counter(), {}
    try:
        while update < total_updates:
            update += 1
            model.eval()
            # ============================================================ rollout into the buffer
            for _ in range(T):
                tick = time.perf_counter()
                env_steps_now = (update - 1) * cfg.steps_per_update
                found, steps = env.sim.targets_found.clone(), env.sim.step_count.clone()
                inputs = model.prepare(obs["grid"], obs.get("pheromone"), goal_hint=obs.get("goal_hint"))
                actions = learner.act(inputs, sampler, env_steps_now)
                before = {key: value.clone() for key, value in obs.items()}
                tock = time.perf_counter()
                obs, reward, terminated, truncated, info = env.step(actions)
                timers["simulator"] += time.perf_counter() - tock
                timers["rollout_forward"] += tock - tick
                buffer.add(before, actions, reward, terminated, truncated, found, steps)
                final = info.get("final")
                if final is not None:
                    ids = final["env_ids"]
                    team_returns = final["episode_return"].sum(dim=1).tolist()
                    window["returns"] += team_returns
                    window["lengths"] += final["episode_length"].tolist()
                    window["success"] += terminated[ids].tolist()
                    window["targets"] += final["targets_found"].tolist()
                    recent_returns.extend(team_returns)
                    if cfg.curriculum:
                        for episode_return in team_returns:
                            curriculum.observe(episode_return)
                        env.config.max_steps = curriculum.limit

            # ============================================================ gradient steps
            tick = time.perf_counter()
            model.train()
            stats: dict[str, list[float]] = {}
            if len(buffer) >= cfg.offpolicy.learning_starts and buffer.can_sample(cfg.offpolicy.n_step):
                for _ in range(cfg.offpolicy.gradient_steps):
                    batch = buffer.sample(cfg.offpolicy.batch_size, cfg.offpolicy.n_step, cfg.gamma)
                    result = learner.learn(batch)
                    _check_finite(update, "a gradient step", result, last_good)
                    for key, value in result.items():
                        stats.setdefault(key, []).append(value)
                    samples_trained += cfg.offpolicy.batch_size * U
            bad = [name for name, p in learner.named_parameters() if not bool(torch.isfinite(p).all())]
            if bad:
                _check_finite(update, "after the optimiser step", {f"weights of {bad[0]}": math.nan}, last_good)
            timers["update"] += time.perf_counter() - tick

            # ============================================================ validation
            out_of_time = bool(cfg.time_limit_minutes) and \
                wall_before + time.perf_counter() - wall_start >= 60.0 * cfg.time_limit_minutes
            last = update == total_updates or out_of_time
            validation = None
            if validator is not None and (update % cfg.validate_every == 0 or last):
                validation = validator.run(validation_policy)
                validation_seconds += validation.seconds
                if validation.better_than(best_validation):
                    best_validation = validation
                    save_best_policy(model, network_info, validation, update, run_dir / BEST_POLICY_NAME)

            # ============================================================ log
            env_steps = update * cfg.steps_per_update
            if update % cfg.log_every == 0 or last or validation is not None:
                run_time = time.perf_counter() - wall_start
                busy = sum(timers.values()) or 1.0
                row = {
                    "update": update, "env_steps": env_steps, "agent_steps": env_steps * U,
                    "wall_time": round(wall_before + run_time, 3),
                    "agent_steps_per_s": (update - start_update) * cfg.steps_per_update * U / max(run_time, 1e-9),
                    "samples_per_s": samples_trained / max(timers["update"], 1e-9),
                    "episodes": len(window["returns"]), "episode_return": _mean(window["returns"]),
                    "episode_length": _mean(window["lengths"]), "success_rate": _mean(window["success"]),
                    "targets_found": _mean(window["targets"]), "curriculum_limit": env.config.max_steps,
                    "best_return": curriculum.best_return if math.isfinite(curriculum.best_return) else math.nan,
                    **{key: _mean(stats.get(key, [])) for key in
                       ("loss", "actor_loss", "q_total", "entropy", "alpha", "grad_norm", "grad_norm_actor")},
                    # The epsilon this update's rollout acted with.
                    "epsilon": learner.epsilon((update - 1) * cfg.steps_per_update) if hasattr(learner, "epsilon")
                    else math.nan,
                    "lr": cfg.lr, "replay_rows": len(buffer), "replay_gb": buffer.nbytes() / 1e9,
                    "val_success_rate": validation.success_rate if validation else math.nan,
                    "val_average_steps": validation.average_steps if validation else math.nan,
                    "val_targets_found": validation.targets_found if validation else math.nan,
                    "best_val_success_rate": best_validation.success_rate if best_validation else math.nan,
                    "best_val_average_steps": best_validation.average_steps if best_validation else math.nan,
                    **{f"share_{key}": value / busy for key, value in timers.items()},
                    **{f"seconds_{key}": value for key, value in timers.items()},
                    "seconds_validation": validation_seconds,
                }
                log.write(row)
                window = {key: [] for key in window}
                if bar is not None:
                    bar.set_postfix({"steps/s": f"{row['agent_steps_per_s']:.0f}",
                                     "return": f"{_mean(recent_returns):.1f}", "limit": env.config.max_steps},
                                    refresh=False)

            # ============================================================ checkpoint
            finished = (cfg.curriculum and cfg.stop_at_curriculum_end and curriculum.finished) or out_of_time
            if update % cfg.checkpoint_every == 0 or update == total_updates or finished:
                save_checkpoint({
                    **progress_state(update, env_steps, curriculum, env, sampler, best_validation,
                                     wall_before + time.perf_counter() - wall_start, cfg, world),
                    "algo": cfg.algo, "model": model.state_dict(), "network": network_info,
                    "learner": learner.state_dict(), "replay": buffer.state_dict(),
                }, checkpoint_path)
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
        if bar is not None:
            bar.close()
        log.close()
    return row
