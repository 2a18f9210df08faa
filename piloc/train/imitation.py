"""Imitation of late Frontier: the ``late-frontier`` fallback's moves taught to the policy itself.

The ``late-frontier`` fallback planner (``plugins/fallback.py``) lifts the
learned policy's success rate above the Frontier baseline's, but at
evaluation it is a hybrid: a planner makes a quarter of the moves. With
``train.imitation_weight`` above 0 MAPPO adds a term to its loss that asks
the policy to make those moves itself (DAgger's labelling: the policy
drives the rollout, a teacher only labels the states it reaches):

    L_imitation = weight * sum_labelled(-log pi(a_teacher | o)) / samples

where a sample is labelled when its episode is at step
``train.imitation_after`` or later and the Frontier planner run beside the
policy (:class:`piloc.env.goal_hint.GoalHint`) walks that agent to a
frontier; ``a_teacher`` is the planner's move. Agents whose map has no
frontier left are not labelled, as the fallback hands them back to the
policy. The planner is the fallback's step for step only when it chooses
its goals at ``imitation_after`` as the fallback does: with the model
option ``plan_hint_fresh`` (``model=egocentric-lean-goal-fresh``) or with
``imitation_after=0``. Otherwise it holds goals chosen earlier in the
episode, from where the policy had walked the agent by then, and 6-30% of
the late moves differ (``tests/test_goal_hint.py``). The label reads only
the agent's own map and the claims of teammates in comm range, so the
trained policy stays decentralised, and it needs no planner at evaluation.

Dividing by all samples, not only the labelled ones, keeps the term's
weight per labelled sample fixed while the share of late samples grows
with the curriculum's episode limit.
"""

from __future__ import annotations

import torch

from piloc.train.features import MASKED_LOGIT

#: Label of a sample that is not imitated.
NO_LABEL = -1


def teacher_labels(env, after: int) -> torch.Tensor:
    """The move the late-frontier fallback would make for each agent now, or :data:`NO_LABEL`.

    Args:
        env: a :class:`~piloc.env.batched.PilocEnv` built with a goal hint
            (``make_env`` plans one when ``train.imitation_weight`` > 0).
        after: the first episode step that is labelled.
    Returns:
        int64 [B, U]: the Frontier planner's move (0-3) for agents walking to
        a frontier in environments at step ``after`` or later, -1 elsewhere.
    Raises:
        ValueError: when the env plans no goal hint.
    """
    hint = env.goal_hint
    if hint is None:
        raise ValueError("train.imitation_weight > 0 learns from the Frontier planner's moves, but the training env "
                         "plans no goal hint: build it with piloc.env.build.make_env from a config whose "
                         "train.imitation_weight is above 0, or with goal_hint=True")
    late = env.sim.step_count.to(hint.hint.device) >= after                      # [B]
    labelled = late[:, None] & hint.frontier_goals()                             # [B, U]
    return torch.where(labelled, hint.moves, NO_LABEL)


def hint_weight_log_probs(model, inputs: dict[str, torch.Tensor], logits: torch.Tensor) -> torch.Tensor:
    """Log-probabilities equal to ``log_softmax(logits)`` whose gradient reaches only the planner-hint weight.

    ``train.imitation_teaches=hint-weight``: the imitation term then moves one
    scalar, the actor's ``goal_hint_weight``, and the network's layers learn
    from MAPPO's loss alone. The values are unchanged; the gradient is that of
    ``logits.detach() + term - term.detach()`` with ``term`` the planner's hint
    term of the logits (:meth:`~piloc.train.egocentric.EgocentricActorCritic.planner_hint_logits`).

    Args:
        model: an egocentric actor-critic with ``plan_hint_flag``.
        inputs: the minibatch's prepared inputs, [K, U, ...].
        logits: float32 [K, U, 4], ``model.logits_of(inputs)``.
    Returns:
        float32 [K, U, 4].
    """
    term = model.planner_hint_logits(inputs)
    return torch.log_softmax(logits.float().detach() + (term - term.detach()), dim=-1)


def imitation_loss(log_probs: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    """The imitation term (before its weight) and what to log about it.

    Args:
        log_probs: float32 [K, U, 4], the policy's masked log-probabilities.
        labels: int64 [K, U], teacher moves or :data:`NO_LABEL`.
    Returns:
        the loss, a float32 scalar: the labelled samples' summed
        cross-entropy divided by all ``K * U`` samples (0 with none
        labelled); and floats ``imitation_share`` (labelled / all),
        ``imitation_loss`` (mean cross-entropy of the labelled ones) and
        ``imitation_agreement`` (how often the policy's likeliest move is the
        teacher's), NaN when none is labelled.
    """
    chosen = log_probs.gather(-1, labels.clamp(min=0).unsqueeze(-1)).squeeze(-1)
    # The planner walks known-free cells, so its move is never one the action mask
    # refuses; should one be, it is left out rather than pay a cross-entropy of 1e9.
    labelled = (labels != NO_LABEL) & (chosen > MASKED_LOGIT / 2)
    cross_entropy = torch.where(labelled, -chosen, torch.zeros_like(chosen))
    loss = cross_entropy.sum() / labels.numel()
    count = int(labelled.sum())
    with torch.no_grad():
        stats = {
            "imitation_share": count / labels.numel(),
            "imitation_loss": float(cross_entropy.sum()) / count if count else float("nan"),
            "imitation_agreement": float((log_probs.argmax(-1) == labels)[labelled].float().mean())
            if count else float("nan"),
        }
    return loss, stats
