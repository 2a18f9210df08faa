"""Reset placement follows SPEC: distinct cells, every allowed placement equally likely."""

import numpy as np
import torch

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.sim import kernels as K
from piloc.sim.config import WorldConfig

SIDE, BATCH, RESETS = 20, 2_000, 50


def placements():
    """int64 [RESETS * BATCH, U + G] flat cells of the agents, then the targets, on an all-free 20x20 map."""
    world = WorldConfig(map_size=SIDE, n_agents=2, n_targets=6)
    env = make_env(load_config("piloc"), BATCH, world=world, maps=np.ones((1, SIDE, SIDE), bool))
    cells = []
    for seed in range(RESETS):
        env.reset(seed=seed)
        agents = env.sim.positions.long()
        targets = env.sim.targets[..., K.TARGET_ROW : K.TARGET_COL + 1].long()
        both = torch.cat([agents, targets], dim=1)
        cells.append(both[..., 0] * SIDE + both[..., 1])
    return torch.cat(cells).numpy()


def test_every_entity_gets_its_own_cell_and_each_cell_is_equally_likely():
    cells = placements()
    n = len(cells)
    assert all(len(set(row)) == row.size for row in cells[:2000]), "two entities share a cell"
    sorted_rows = np.sort(cells, axis=1)
    assert (np.diff(sorted_rows, axis=1) > 0).all(), "two entities share a cell"
    # The second agent lands just after the first no more often than anywhere else: 1/399.
    # (Moving on to the next untaken cell, as placement once did, made it twice as likely.)
    after_first = np.mean(cells[:, 1] == (cells[:, 0] + 1) % (SIDE * SIDE))
    assert abs(after_first - 1 / 399) < 5.5e-4, after_first
    # Every entity's cell is uniform over the 400 cells (chi-square, 399 degrees of freedom:
    # mean 399, sd 28; 560 is more than five sd above).
    for entity in (0, 1, 7):
        counts = np.bincount(cells[:, entity], minlength=SIDE * SIDE)
        expected = n / (SIDE * SIDE)
        chi2 = float(((counts - expected) ** 2 / expected).sum())
        assert chi2 < 560, (entity, chi2)
