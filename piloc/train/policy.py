"""Trained policies for evaluation: load a run's ``policy.pt`` (or ``checkpoint.pt``) and act.

Every file is verified on load (:mod:`piloc.train.checkpoints`).

The evaluator's contract (``piloc.eval.policies``): ``load_policy(path)``
returns an object with ``act(observation, deterministic) -> int64 [B, U]``.
Only the actor acts; agents decide from their own observation (decentralised
execution), so ``state`` is never read here.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from piloc.train.checkpoints import DamagedFileError, load_verified, save_verified
from piloc.train.device import torch_device
from piloc.train.models import model_from_info


def policy_file(model: nn.Module, network_info: dict, actor_only: bool = False) -> dict:
    """The contents of ``policy.pt``: how to build the network, and its weights.

    ``actor_only`` keeps only the actor's weights (half the size): enough to
    act and evaluate, which is what shipped policies are for; the critic of
    a model loaded from such a file is freshly initialised.
    """
    # On the CPU whatever device trained it, so the file loads on any machine
    # (on the CPU, .cpu() returns the tensor itself: no copy).
    weights = {name: value.cpu() for name, value in model.state_dict().items()}
    if actor_only:
        weights = {name: value for name, value in weights.items() if name.startswith("actor.")}
    return {"network": network_info, "model": weights, "parts": ["actor"] if actor_only else ["actor", "critic"]}


def read_policy_file(path, map_location: str = "cpu") -> dict:
    """The verified contents of a ``policy.pt`` or ``checkpoint.pt`` file: its ``network`` record and ``model`` weights.

    Raises:
        FileNotFoundError: no file at ``path``.
        DamagedFileError: a damaged file, or one that is not a policy or checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path} (no such file); a run folder holds policy.pt and "
                                "checkpoint.pt")
    saved = load_verified(path, map_location=map_location)
    if "network" not in saved or "model" not in saved:
        raise DamagedFileError(f"{path} is not a piloc policy or checkpoint file (no 'network' and 'model' entries)")
    return saved


def load_model(path, map_location: str = "cpu", device: str = "cpu") -> nn.Module:
    """The actor-critic (:mod:`piloc.train.models`) saved in a ``policy.pt`` or ``checkpoint.pt`` file, in eval mode.

    ``device`` ("cpu" or "cuda", :mod:`piloc.train.device`) is where the model computes.
    """
    target = torch_device(device, "eval.device")
    saved = read_policy_file(path, map_location)
    model = model_from_info(saved["network"])
    if saved.get("parts", ["actor", "critic"]) == ["actor"]:
        missing, unexpected = model.load_state_dict(saved["model"], strict=False)
        if unexpected or any(not name.startswith("critic.") for name in missing):
            raise ValueError(f"{path}: the actor's weights do not fit its recorded network "
                             f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    else:
        model.load_state_dict(saved["model"])
    # Which trainer made it: a QMIX network's outputs are Q-values, so it acts greedily.
    model.trained_by = saved["network"].get("algo", "mappo")
    return model.to(target).eval()


def export_policy(source, destination) -> Path:
    """Write the actor of a ``policy.pt`` / ``checkpoint.pt`` as an actor-only policy file (atomically)."""
    saved = load_verified(source)
    model = load_model(source)
    destination = Path(destination)
    destination.parent.mkdir(parents=True, exist_ok=True)
    save_verified(policy_file(model, saved["network"], actor_only=True), destination, "policy")
    return destination


class TrainedPolicy:
    """The shared actor acting for every agent of a batch.

    Args:
        model: a trained actor-critic (:mod:`piloc.train.models`); its logits are
            already masked when the model was trained with ``action_mask``.
        seed: seeds the sampling of non-deterministic actions (drawn on the CPU
            wherever the model computes, so a seed gives one stream on every device).
    """

    def __init__(self, model: nn.Module, seed: int = 0):
        self.model = model
        self.generator = torch.Generator().manual_seed(seed)
        #: QMIX's outputs are action values, not logits: it always takes the best move.
        self.greedy_only = getattr(model, "trained_by", "mappo") == "qmix"

    def act(self, observation: dict[str, torch.Tensor], deterministic: bool = True,
            draws: torch.Tensor | None = None) -> torch.Tensor:
        """int64 [B, U] actions for an env observation (``grid`` [B, U, 3, N, N], ``pheromone``).

        ``deterministic``: the most probable action; otherwise a sample of the
        actor's Categorical distribution, drawn from the policy's generator or,
        given ``draws`` (float64 [B, U] uniforms in [0, 1)), by inverting each
        agent's cumulative distribution at its draw. The evaluator passes draws
        hashed from each environment's seed and step, so an episode's actions
        do not depend on the batch it is played in. A QMIX network always acts
        greedily (its outputs are Q-values).
        """
        grid = observation["grid"]
        with torch.no_grad():
            logits = self.model.logits(grid, observation.get("pheromone"), observation.get("goal_hint")).cpu()
        if deterministic or self.greedy_only:
            return logits.argmax(dim=-1).to(grid.device)
        if draws is not None:
            return inverse_cdf_sample(torch.softmax(logits, dim=-1), draws.cpu()).to(grid.device)
        probabilities = torch.softmax(logits, dim=-1).reshape(-1, logits.shape[-1])
        actions = torch.multinomial(probabilities, 1, generator=self.generator).reshape(logits.shape[:-1])
        return actions.to(grid.device)


def inverse_cdf_sample(probabilities: torch.Tensor, draws: torch.Tensor) -> torch.Tensor:
    """int64 [...] samples of the categorical ``probabilities`` [..., A] at uniforms ``draws`` [...] in [0, 1).

    The draw is scaled by each row's total mass (in float64, so it stays below
    it), and the sample is the first action whose cumulative probability
    exceeds it: an action of probability 0 (a masked move) adds nothing to
    the cumulative sum, so it is never picked.
    """
    cdf = probabilities.double().cumsum(dim=-1)
    point = draws.double() * cdf[..., -1]
    return torch.searchsorted(cdf, point.unsqueeze(-1), right=True).squeeze(-1)


def load_policy(path, seed: int = 0, device: str = "cpu") -> TrainedPolicy:
    """The evaluator's entry point: a :class:`TrainedPolicy` from a policy or checkpoint file, computing on ``device``."""
    return TrainedPolicy(load_model(path, device=device), seed)
