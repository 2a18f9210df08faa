"""The omniscient reference: true distances, one target per agent, shortest walks, and a yardstick below Frontier."""

from collections import deque

import numpy as np
import torch

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.eval.config import eval_config
from piloc.eval.omniscient import UNREACHED, OmniscientReference
from piloc.eval.policies import make_policy
from piloc.eval.runner import evaluate
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig
from piloc.sim.kernels import MOVE_COLS, MOVE_ROWS


def python_bfs(free: np.ndarray, start) -> np.ndarray:
    n = free.shape[0]
    distance = np.full((n, n), UNREACHED, dtype=np.int64)
    distance[start] = 0
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        for dr, dc in zip(MOVE_ROWS, MOVE_COLS):
            nr, nc = r + dr, c + dc
            if 0 <= nr < n and 0 <= nc < n and free[nr, nc] and distance[nr, nc] == UNREACHED:
                distance[nr, nc] = distance[r, c] + 1
                queue.append((nr, nc))
    return distance


def dungeon_env(batch=6, **world):
    return make_env(load_config("piloc"), batch, world=WorldConfig(**world), maps=load_dungeon("test").subset(range(20)))


def test_its_distances_are_breadth_first_searches_over_the_true_map():
    env = dungeon_env()
    env.reset(seed=4)
    for _ in range(5):
        env.step(torch.randint(0, 4, (6, 2)))
    reference = OmniscientReference()
    distance = reference.distances(env.sim)
    maps = env.sim.pool.numpy()
    for b in range(6):
        free = maps[int(env.sim.env_info[b, 0])] != 0
        for g, (row, col, found) in enumerate(env.sim.targets[b].tolist()):
            expected = python_bfs(free, (row, col)) if not found else np.full(free.shape, UNREACHED)
            assert np.array_equal(distance[b, g].numpy(), expected), (b, g)


def test_each_agent_walks_one_step_closer_to_its_own_target():
    env = dungeon_env(n_targets=6)
    observation = env.reset(seed=9)
    reference = OmniscientReference()
    distance = reference.distances(env.sim).to(torch.int64)
    cells = env.sim.positions.to(torch.int64)
    N = distance.shape[-1]
    here = cells[..., 0] * N + cells[..., 1]
    to_target = distance.reshape(6, 6, N * N).gather(2, here[:, None, :].expand(6, 6, 2)).transpose(1, 2)
    goals = reference._assign(to_target)
    assert (goals[:, 0] != goals[:, 1]).all(), "two agents never share a target while others are left"
    actions = reference.act(observation, env).to(torch.int64)
    for b in range(6):
        for i in range(2):
            r, c = cells[b, i].tolist()
            nr, nc = r + MOVE_ROWS[actions[b, i]], c + MOVE_COLS[actions[b, i]]
            field = distance[b, goals[b, i]]
            assert field[nr, nc] == field[r, c] - 1, (b, i)


def test_it_finds_every_target_faster_than_frontier_on_the_same_scenarios():
    config = load_config("piloc")
    settings = eval_config(config, scenarios=24)
    omniscient = evaluate(config, make_policy("omniscient"), settings)
    frontier = evaluate(config, make_policy("frontier"), settings)
    assert omniscient.metrics["SR"].value == 1.0
    assert omniscient.metrics["AS"].value < 0.6 * frontier.metrics["AS"].value
