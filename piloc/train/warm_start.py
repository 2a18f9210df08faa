"""Starting a run from a trained policy file's weights (``train.init_from``), and training only part of it.

A run normally starts from freshly initialised weights. ``train.init_from=PATH``
starts it from the weights of a policy file instead (a shipped ``NAME.pt``, a
run's ``policy.pt``, ``policy-best.pt`` or ``checkpoint.pt``), so a second stage
can build on a trained first one: for example a late head
(``plan_hint_late_head``) taught by imitation on top of a default model's
PPO-trained play (docs/how-to/train.md, "The default's play with a learned
late head").

What is copied (:func:`init_from_file`): every weight of the file whose name and
shape the new network also has. The new network may be the file's network
with the late-head options added; the weights those options add start from
the file's, so the new network first plays exactly as the file did:

* ``actor.out_late`` (the late head's output layer) starts as a copy of
  ``actor.out`` (the early play's output layer);
* ``actor.goal_hint_weight`` (the planner's hint weight) starts as
  ``actor.hint_weight`` (the own-map hint's weight);
* ``actor.hidden.weight`` gains one input column for ``hint_shown``
  (``plan_hint_flag``), which starts at zero, so the hidden layer reads the
  same features as before.

Any other weight whose shape differs is an error naming it. An actor-only file
(a shipped policy) leaves the critic freshly initialised.

``train.trainable=late-head`` freezes everything but the late head
(``out_late`` and ``goal_hint_weight``, :func:`freeze_all_but_late_head`): the
early play, its output layer and the critic keep the file's (or their initial)
weights, and only the imitation term moves the late head.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from piloc.train.checkpoints import DamagedFileError
from piloc.train.policy import read_policy_file

#: Weights a late-head network adds, and the file's weight each starts from.
STARTS_FROM = {
    "actor.out_late.weight": "actor.out.weight",
    "actor.out_late.bias": "actor.out.bias",
    "actor.goal_hint_weight": "actor.hint_weight",
}
#: The hidden layer's weight: it may gain input columns (``hint_shown``), which start at zero.
WIDENED = "actor.hidden.weight"


def init_from_file(model: nn.Module, path) -> dict[str, list[str]]:
    """Copy the weights of the policy file at ``path`` into ``model`` (module doc).

    Args:
        model: a freshly built actor-critic (:mod:`piloc.train.models`).
        path: a policy or checkpoint file (verified on load).
    Returns:
        what was done, by kind: ``copied`` (same name and shape), ``started``
        (a late-head weight started from the file's early one), ``widened``
        (the hidden layer, with zero columns added) and ``fresh`` (weights the
        file does not have, left as initialised: the critic of an actor-only
        file).
    Raises:
        FileNotFoundError: no file at ``path``.
        DamagedFileError: a damaged file, or not a policy or checkpoint.
        ValueError: a weight the network has and the file has in another
            shape, or a file weight the network has no place for.
    """
    path = Path(path)
    try:
        source = read_policy_file(path)["model"]
    except (FileNotFoundError, DamagedFileError) as error:
        raise type(error)(f"train.init_from={path}: {error}") from error
    target = model.state_dict()
    unplaced = sorted(set(source) - set(target))
    if unplaced:
        raise ValueError(f"train.init_from={path}: the network being trained has no place for the file's "
                         f"{', '.join(unplaced[:4])}; start from a file of the same model (train.network.model) "
                         "or of the same model without the late-head options")
    report: dict[str, list[str]] = {"copied": [], "started": [], "widened": [], "fresh": []}
    state = {}
    for name, value in target.items():
        if name in source and source[name].shape == value.shape:
            state[name], kind = source[name], "copied"
        elif name in source and name == WIDENED and _widens(source[name], value):
            # The added input columns (hint_shown) start at zero: the layer reads what it read before.
            widened = torch.zeros_like(value)
            widened[:, :source[name].shape[1]] = source[name]
            state[name], kind = widened, "widened"
        elif name in source:
            raise ValueError(f"train.init_from={path}: {name} is {tuple(source[name].shape)} in the file and "
                             f"{tuple(value.shape)} in the network being trained; only the model's own options "
                             "and the late-head options (plan_hint_flag, plan_hint_late_head) may differ")
        elif name in STARTS_FROM and STARTS_FROM[name] in source \
                and source[STARTS_FROM[name]].shape == value.shape:
            state[name], kind = source[STARTS_FROM[name]], "started"
        else:
            state[name], kind = value, "fresh"
        report[kind].append(name)
    model.load_state_dict(state)
    return report


def _widens(old: torch.Tensor, new: torch.Tensor) -> bool:
    """Whether ``new`` is ``old`` (a 2-D weight) with more input columns."""
    return old.dim() == new.dim() == 2 and old.shape[0] == new.shape[0] and old.shape[1] < new.shape[1]


def freeze_all_but_late_head(model: nn.Module) -> list[nn.Parameter]:
    """Turn off the gradients of every parameter but the late head's; returns the late head's.

    A frozen parameter gets no gradient, so the optimiser leaves it as it is
    (Adam skips a parameter whose gradient is None). ``TrainConfig.validate``
    refuses ``trainable=late-head`` for a network without a late head; this
    raises a ValueError for one all the same.
    """
    actor = model.actor
    keep = actor.late_head_parameters() if hasattr(actor, "late_head_parameters") else []
    if not keep:
        raise ValueError("this network has no late head (train.network.egocentric.plan_hint_late_head) to train")
    kept = {id(parameter) for parameter in keep}
    for parameter in model.parameters():
        parameter.requires_grad_(id(parameter) in kept)
    return keep
