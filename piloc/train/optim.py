"""The optimiser step every trainer takes: Adam and gradient-norm clipping, in their fused forms.

torch's default Adam on the CPU loops over the parameters and runs about ten
elementwise ops on each; ``fused=True`` (CPU and CUDA since torch 2.4) does
one pass per tensor with the same update rule. On the lean actor-critic
(0.62 M parameters, 2026-12-20, 2 threads) one step took 3.6 ms looped and
1.1 ms fused, about 4% of a MAPPO minibatch; clipping both nets' gradients
took 1.6 ms looped and 1.1 ms with ``foreach``.

A run resumed from a checkpoint written before (whose saved parameter groups
say ``fused: None``) keeps the looped step: ``load_state_dict`` restores the
groups' settings, so it resumes exactly as it ran.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


def adam(params, eps: float, lr: float = 1e-3) -> torch.optim.Adam:
    """``torch.optim.Adam`` over ``params`` (tensors, or groups with their own ``lr``), with the fused kernel."""
    return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)


def clip_grad_norm(parameters: Iterable[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scale the gradients of ``parameters`` to a total 2-norm of at most ``max_norm``; returns the norm before."""
    return torch.nn.utils.clip_grad_norm_(parameters, max_norm, foreach=True)
