"""The plan hint of ``model=egocentric-hint``: a BFS on the agent's own map to its nearest frontier or stalest cell."""

import math
from collections import deque
from dataclasses import replace

import pytest
import torch
from small_world import TINY_NET, WORLD, tiny_env
from test_egocentric import SMALL, lived_in_observation

from piloc.config import ConfigError, load_config, train_config
from piloc.sim.kernels import CODE_FREE, CODE_OBSTACLE, CODE_UNKNOWN
from piloc.train import features as feat
from piloc.train.egocentric import EgocentricActorCritic
from piloc.train.mappo import train
from piloc.train.plan_hint import COL_STEP, ROW_STEP, plan_hints
from piloc.train.policy import load_policy

LEFT, UP, RIGHT, DOWN = range(4)


def reference_hint(obstacle, marks, row, col) -> int:
    """The module doc's rule in plain Python: the first move towards the goal, or -1 without one."""
    n = len(obstacle)

    def on_grid(r, c):
        return 0 <= r < n and 0 <= c < n

    first = {(row, col): None}
    queue = deque([(row, col)])
    stalest, stalest_code = -1, -1
    while queue:
        r, c = queue.popleft()
        if (r, c) != (row, col):
            if any(on_grid(r + dr, c + dc) and obstacle[r + dr][c + dc] == CODE_UNKNOWN
                   for dr, dc in zip(ROW_STEP, COL_STEP)):
                return first[(r, c)]
            if marks[r][c] <= 250 and marks[r][c] > stalest_code:
                stalest, stalest_code = first[(r, c)], marks[r][c]
        for move, (dr, dc) in enumerate(zip(ROW_STEP, COL_STEP)):
            nr, nc = r + dr, c + dc
            if on_grid(nr, nc) and (nr, nc) not in first and obstacle[nr][nc] == CODE_FREE:
                first[(nr, nc)] = move if (r, c) == (row, col) else first[(r, c)]
                queue.append((nr, nc))
    return stalest


def hint_of(obstacle: torch.Tensor, marks: torch.Tensor, row: int, col: int) -> int:
    """The kernel's hint for one hand-made map, as a move index (-1 for none)."""
    n = obstacle.shape[-1]
    grid = torch.zeros(1, 3, n, n, dtype=torch.uint8)
    grid[0, 0], grid[0, 1] = obstacle, marks
    hint = plan_hints(grid, torch.tensor([[row, col]], dtype=torch.int32))[0]
    assert sorted(hint.tolist()) in ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]), "the hint is one-hot or zero"
    return int(hint.argmax()) if hint.any() else -1


def test_the_hint_leads_through_a_one_cell_opening_to_the_unknown_room_behind_it():
    # A known room (rows 1-5, cols 1-5) walled in, with one opening at (3, 6) into a corridor
    # whose far end (3, 8) borders unknown cells: the only frontier. The agent stands at (5, 1),
    # far from the opening; shortest ways start upwards or rightwards, and among shortest paths the
    # BFS tree takes the one whose moves come first in the action order (left, up, right, down): up.
    n = 10
    obstacle = torch.full((n, n), CODE_OBSTACLE, dtype=torch.uint8)
    obstacle[1:6, 1:6] = CODE_FREE
    obstacle[3, 6:9] = CODE_FREE
    obstacle[3, 9] = CODE_UNKNOWN
    marks = torch.full((n, n), 5, dtype=torch.uint8)
    assert hint_of(obstacle, marks, 5, 1) == UP
    assert hint_of(obstacle, marks, 1, 5) == DOWN  # from the top right corner: the wall on its right, so down to row 3 first
    assert hint_of(obstacle, marks, 3, 7) == RIGHT  # in the corridor: on to the frontier


def test_without_a_frontier_the_hint_leads_to_the_stalest_cell_and_the_nearest_of_equally_stale_ones():
    n = 7
    obstacle = torch.full((n, n), CODE_FREE, dtype=torch.uint8)
    marks = torch.full((n, n), 10, dtype=torch.uint8)
    marks[6, 3] = 200  # the stalest cell, straight below the agent at (0, 3)
    assert hint_of(obstacle, marks, 0, 3) == DOWN
    marks[3, 0] = 250  # a staler one (saturated) to the left
    marks[3, 6] = 250  # and an equally stale one to the right, as near: BFS order (left first) decides
    assert hint_of(obstacle, marks, 0, 3) == LEFT
    marks[2, 6] = 250  # now an equally stale cell one step nearer on the right wins
    assert hint_of(obstacle, marks, 0, 3) == RIGHT
    marks[3, 3] = 255  # a never-seen code is not a time mark: it is no goal
    assert hint_of(obstacle, marks, 2, 3) == RIGHT


def test_an_agent_walled_in_alone_gets_no_hint_and_its_own_cell_is_never_the_goal():
    n = 5
    obstacle = torch.full((n, n), CODE_OBSTACLE, dtype=torch.uint8)
    obstacle[2, 2] = CODE_FREE
    marks = torch.full((n, n), 250, dtype=torch.uint8)
    assert hint_of(obstacle, marks, 2, 2) == -1
    obstacle[2, 1] = CODE_UNKNOWN  # the agent's own cell borders the unknown, but a hint needs another cell
    assert hint_of(obstacle, marks, 2, 2) == -1


def test_hints_on_lived_in_observations_match_the_reference_bfs():
    observation, env = lived_in_observation(size=30, batch=12, steps=30)
    grid = observation["grid"]
    flat = grid.reshape(-1, *grid.shape[2:])
    rows, cols = feat.agent_cells(flat[:, 2])
    hints = plan_hints(flat, torch.stack([rows, cols], 1).to(torch.int32))
    moves = [int(h.argmax()) if h.any() else -1 for h in hints]
    expected = [reference_hint(flat[k, 0].tolist(), flat[k, 1].tolist(), int(rows[k]), int(cols[k]))
                for k in range(len(flat))]
    assert moves == expected
    assert sum(move >= 0 for move in moves) == len(moves), "agents mid-episode always have somewhere to go"
    # A hinted move is always one the action mask allows: it goes to a known-free neighbour.
    mask = feat.action_mask(flat[:, 0], rows, cols)
    assert all(bool(mask[k, move]) for k, move in enumerate(moves))


def test_a_hint_reads_only_its_own_agents_map():
    observation, _ = lived_in_observation(size=30, batch=4, steps=20)
    flat = observation["grid"].reshape(-1, *observation["grid"].shape[2:]).clone()
    rows, cols = feat.agent_cells(flat[:, 2])
    cells = torch.stack([rows, cols], 1).to(torch.int32)
    before = plan_hints(flat, cells)
    flat[1:, 0] = CODE_UNKNOWN  # every other sample forgets its whole map
    after = plan_hints(flat, cells)
    assert torch.equal(before[0], after[0])


@pytest.mark.parametrize("critic_input", ["state", "local"])
def test_the_hint_model_feeds_the_hint_to_the_actor_and_its_logits_follow_it(critic_input):
    config = load_config("piloc", ["model=egocentric-hint"])
    network = train_config(config).network
    assert network.egocentric.plan_hint
    network.egocentric = replace(SMALL, plan_hint=True)
    network.critic_input = critic_input
    torch.manual_seed(0)
    observation, _ = lived_in_observation(size=30, batch=3, steps=15)
    model = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, network)
    inputs = model.prepare(observation["grid"], observation["pheromone"], observation["state"],
                           torch.zeros(3, 2))
    assert inputs["hint"].shape == (3, 2, 4)
    base = model.logits_of(inputs)
    changed = dict(inputs, hint=inputs["hint"].roll(1, dims=-1))
    assert not torch.equal(model.logits_of(changed), base), "the actor reads the hint"
    if critic_input == "local":
        assert not torch.equal(model.value_of(changed), model.value_of(inputs)), "IPPO's critic reads it too"
    assert train_config(load_config("piloc")).network.egocentric.plan_hint, "the default model reads the hint"
    plain = load_config("piloc", ["model=egocentric"])
    assert not train_config(plain).network.egocentric.plan_hint, "model=egocentric has none"


def test_the_hint_bias_starts_the_actor_on_the_hinted_move_and_is_an_actor_weight():
    network = train_config(load_config("piloc", ["model=egocentric-hint-bias"])).network
    assert network.egocentric.plan_hint and network.egocentric.plan_hint_bias == 2.0
    network.egocentric = replace(SMALL, plan_hint=True, plan_hint_bias=2.0)
    torch.manual_seed(0)
    observation, _ = lived_in_observation(size=30, batch=4, steps=15)
    model = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, network)
    inputs = model.prepare(observation["grid"], observation["pheromone"], observation["state"], torch.zeros(4, 2))
    hinted = inputs["hint"].sum(dim=-1) == 1
    assert hinted.all(), "every agent 15 steps in still has a frontier"
    probabilities = model.logits_of(inputs).softmax(dim=-1)
    on_hint = (probabilities * inputs["hint"]).sum(dim=-1)
    allowed = inputs["mask"].sum(dim=-1).float()
    # The output layer starts near zero, so the hinted move gets about e^2 / (e^2 + allowed - 1).
    expected = math.exp(2.0) / (math.exp(2.0) + allowed - 1)
    assert torch.allclose(on_hint, expected, atol=0.05), (on_hint, expected)
    # The weight is the actor's, so the actor's optimiser and gradient clip reach it.
    assert any(p is model.actor.hint_weight for p in model.actor.parameters())
    (-on_hint.log().sum()).backward()
    assert model.actor.hint_weight.grad is not None and model.actor.hint_weight.grad < 0, \
        "more weight makes the hinted move likelier"
    without = replace(network, egocentric=replace(SMALL, plan_hint=True))
    assert not hasattr(EgocentricActorCritic(10, 10.0, without).actor, "hint_weight")


def test_the_hint_bias_needs_the_hint():
    with pytest.raises(ConfigError, match="plan_hint_bias=2.0 .* needs plan_hint=true"):
        train_config(load_config("piloc", ["model=egocentric", "train.network.egocentric.plan_hint_bias=2.0"]))


@pytest.mark.parametrize("bias", [0.0, 2.0])
def test_a_hint_model_trains_and_its_policy_file_plays_with_the_hint(tmp_path, bias):
    from test_train import tiny_config

    network = replace(TINY_NET, egocentric=replace(TINY_NET.egocentric, plan_hint=True, plan_hint_bias=bias))
    train(tiny_config(network=network), WORLD, tmp_path / "run", env_factory=tiny_env)
    policy = load_policy(tmp_path / "run" / "policy.pt")
    assert policy.model.cfg.egocentric.plan_hint and policy.model.uses_hint
    assert policy.model.cfg.egocentric.plan_hint_bias == bias
    if bias:
        assert policy.model.actor.hint_weight != bias, "training moved the weight; the policy file kept it"
    observation = tiny_env(WORLD, 3).reset(seed=0)
    inputs = policy.model.prepare(observation["grid"], observation.get("pheromone"))
    assert inputs["hint"].sum(dim=-1).eq(1).all(), "every agent at the start of an episode has a frontier"
    actions = policy.act(observation, deterministic=True)
    assert actions.shape == (3, 2)
