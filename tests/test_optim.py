"""The trainers' optimiser step (piloc/train/optim.py): fused Adam and foreach clipping follow torch's rules."""

import copy

import torch
from torch import nn

from piloc.train.optim import adam, clip_grad_norm


def a_network_and_batches(seed=0):
    generator = torch.Generator().manual_seed(seed)
    network = nn.Sequential(nn.Linear(12, 32), nn.ReLU(), nn.Linear(32, 4))
    batches = [(torch.randn(16, 12, generator=generator), torch.randn(16, 4, generator=generator)) for _ in range(20)]
    return network, batches


def train_steps(network, optimizer, batches, max_norm, clip):
    norms = []
    for inputs, targets in batches:
        loss = (network(inputs) - targets).square().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norms.append(float(clip(network.parameters(), max_norm)))
        optimizer.step()
    return norms


def test_the_fused_adam_and_foreach_clip_take_the_steps_of_torchs_looped_ones():
    network, batches = a_network_and_batches()
    looped, start = copy.deepcopy(network), copy.deepcopy(network)
    fused_norms = train_steps(network, adam(network.parameters(), lr=1e-2, eps=1e-5), batches, 0.5, clip_grad_norm)
    looped_norms = train_steps(looped, torch.optim.Adam(looped.parameters(), lr=1e-2, eps=1e-5, foreach=False),
                               batches, 0.5, lambda p, m: torch.nn.utils.clip_grad_norm_(p, m, foreach=False))
    # The clip is active: the first gradients are larger than the limit.
    assert fused_norms[0] > 0.5
    torch.testing.assert_close(fused_norms, looped_norms, rtol=1e-5, atol=1e-6)
    for fused_weight, looped_weight, first in zip(network.parameters(), looped.parameters(), start.parameters()):
        assert not torch.equal(fused_weight, first), "the steps moved every tensor"
        torch.testing.assert_close(fused_weight, looped_weight, rtol=1e-5, atol=1e-6)


def test_clipping_scales_the_gradients_to_the_limit():
    network, batches = a_network_and_batches(seed=1)
    inputs, targets = batches[0]
    (network(inputs) - targets).square().mean().mul(100.0).backward()
    before = clip_grad_norm(network.parameters(), 0.25)
    after = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in network.parameters()]))
    assert float(before) > 0.25
    torch.testing.assert_close(float(after), 0.25, rtol=1e-5, atol=0.0)
