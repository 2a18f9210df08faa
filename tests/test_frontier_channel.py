"""The actor's frontier channel (``train.network.egocentric.frontier_channel``)."""

from dataclasses import replace

import numpy as np
import torch
from small_world import TINY_NET, WORLD, tiny_env
from test_egocentric import SMALL, lived_in_observation

from piloc.config import load_config, train_config
from piloc.sim.kernels import CODE_FREE, CODE_OBSTACLE, CODE_UNKNOWN
from piloc.train import features as feat
from piloc.train import view_kernels as views
from piloc.train.config import NetworkConfig
from piloc.train.egocentric import EgocentricActorCritic
from piloc.train.mappo import train
from piloc.train.policy import load_policy


def frontier_cells(obstacle: np.ndarray) -> np.ndarray:
    """bool [N, N]: known-free cells with an unknown on-grid 4-neighbour (the plan hint's goal rule)."""
    n = obstacle.shape[0]
    frontier = np.zeros((n, n), dtype=bool)
    for r in range(n):
        for c in range(n):
            if obstacle[r, c] != CODE_FREE:
                continue
            frontier[r, c] = any(0 <= r + dr < n and 0 <= c + dc < n and obstacle[r + dr, c + dc] == CODE_UNKNOWN
                                 for dr, dc in ((0, -1), (-1, 0), (0, 1), (1, 0)))
    return frontier


def cut(grid: torch.Tensor, pheromone=None, radius=5, window=7, block=4):
    rows, cols = feat.agent_cells(grid[:, 2])
    cells = torch.stack([rows, cols], dim=1).int()
    return views.actor_views(grid, cells, pheromone, radius, window, block, 10.0, frontier=True), rows, cols


def test_the_frontier_channel_marks_a_one_cell_doorway_in_both_views():
    n = 20
    grid = torch.zeros(1, 3, n, n, dtype=torch.uint8)
    grid[0, 0] = CODE_UNKNOWN
    grid[0, 0, 4:12, 4:12] = CODE_OBSTACLE        # a known room: walls ...
    grid[0, 0, 5:11, 5:11] = CODE_FREE            # ... around free cells
    grid[0, 0, 8, 11] = CODE_FREE                 # a doorway in the east wall, unknown beyond
    grid[0, 1] = 255
    grid[0, 2, 7, 7] = 255                        # the agent
    (local, coarse), rows, cols = cut(grid)
    assert local.shape[-1] == 5 and coarse.shape[-1] == 4, "one more channel in each view, last"
    marked = (local[0, ..., -1] == 1).nonzero().tolist()
    assert marked == [[8 - 7 + 5, 11 - 7 + 5]], "only the doorway cell borders the unknown"
    blocks = (coarse[0, ..., -1] == 1).nonzero().tolist()
    # Blocks start at agent + 4 * (b - 3) - 2: the doorway (8, 11) is in block row 3, column 4.
    assert blocks == [[3, 4]], "the doorway's block is marked at full strength, not as 1/16"
    assert torch.equal(coarse[..., :3], views.actor_views(grid, torch.tensor([[7, 7]], dtype=torch.int32), None,
                                                         5, 7, 4, 10.0)[1]), "the other channels are unchanged"


def test_the_frontier_channel_on_lived_in_observations_matches_the_reference():
    observation, _ = lived_in_observation(size=30, batch=4, steps=20)
    grid = observation["grid"].flatten(0, 1)
    pheromone = observation["pheromone"].flatten(0, 1)
    (local, coarse), rows, cols = cut(grid, pheromone, radius=6, window=9, block=4)
    plain_local, plain_coarse = views.actor_views(grid, torch.stack([rows, cols], 1).int(), pheromone, 6, 9, 4, 10.0)
    torch.testing.assert_close(local[..., :-1], plain_local, rtol=0, atol=0)
    torch.testing.assert_close(coarse[..., :-1], plain_coarse, rtol=0, atol=0)
    n = grid.shape[-1]
    some = 0
    for k in range(grid.shape[0]):
        frontier = frontier_cells(grid[k, 0].numpy())
        r0, c0 = int(rows[k]), int(cols[k])
        for i in range(13):
            for j in range(13):
                r, c = r0 - 6 + i, c0 - 6 + j
                expected = bool(0 <= r < n and 0 <= c < n and frontier[r, c])
                assert bool(local[k, i, j, -1]) == expected, (k, i, j)
        for bi in range(9):
            for bj in range(9):
                top, left = r0 + 4 * (bi - 4) - 2, c0 + 4 * (bj - 4) - 2
                inside = frontier[max(top, 0):max(top + 4, 0), max(left, 0):max(left + 4, 0)]
                assert float(coarse[k, bi, bj, -1]) == float(inside.any()), (k, bi, bj)
                some += int(inside.any())
    assert some > 0, "20 steps in, the maps still have frontiers"


def test_the_frontier_model_reads_the_channel_and_its_policy_file_keeps_it(tmp_path):
    network = train_config(load_config("piloc", ["model=egocentric-frontier-hint-bias"])).network
    assert network.egocentric.frontier_channel and network.egocentric.plan_hint_bias == 2.0
    default = train_config(load_config("piloc")).network.egocentric
    # The default (egocentric-lean) is this model's inputs through a cheaper network (test_egocentric.py).
    assert default.frontier_channel and default.plan_hint and default.plan_hint_bias == network.egocentric.plan_hint_bias
    plain = train_config(load_config("piloc", ["model=egocentric"])).network.egocentric
    assert not plain.frontier_channel and not plain.plan_hint, "model=egocentric has neither"
    model = EgocentricActorCritic(11, 10.0, NetworkConfig(egocentric=replace(SMALL, frontier_channel=True)))
    observation, _ = lived_in_observation(size=30, batch=2, steps=10)
    inputs = model.prepare(observation["grid"], observation["pheromone"], observation["state"], torch.zeros(2, 2))
    assert inputs["local"].shape[-1] == 6 and inputs["coarse"].shape[-1] == 4
    base = model.logits_of(inputs)
    flipped = dict(inputs, local=inputs["local"].clone(), coarse=inputs["coarse"].clone())
    flipped["local"][..., -1] = 1 - flipped["local"][..., -1]
    assert not torch.equal(model.logits_of(flipped), base), "the actor reads the local channel"
    flipped = dict(inputs, coarse=inputs["coarse"].clone())
    flipped["coarse"][..., -1] = 1 - flipped["coarse"][..., -1]
    assert not torch.equal(model.logits_of(flipped), base), "the actor reads the coarse channel"

    from test_train import tiny_config

    tiny = replace(TINY_NET, egocentric=replace(TINY_NET.egocentric, frontier_channel=True))
    train(tiny_config(network=tiny), WORLD, tmp_path / "run", env_factory=tiny_env)
    policy = load_policy(tmp_path / "run" / "policy.pt")
    assert policy.model.frontier and policy.model.cfg.egocentric.frontier_channel
    observation = tiny_env(WORLD, 3).reset(seed=0)
    assert policy.act(observation, deterministic=True).shape == (3, 2)
