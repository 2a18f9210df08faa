"""Planning on each agent's own map: the batched search, the hybrid fallback, the Frontier baseline."""

from collections import deque

import numpy as np
import pytest
import torch
from piloc_plugins.fallback import HybridPlanner, LateFrontierPlanner

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.eval.frontier import FrontierPolicy
from piloc.sim.config import WorldConfig
from piloc.sim.search import SINCE, GridSearch, saturation_age

# One small world for every hand-made case, so its kernels compile once.
SMALL = WorldConfig(map_size=14, n_targets=3, view_radius=2.0)
N = SMALL.map_size
# Action order and deltas: left, up, right, down.
MOVES = ((0, -1), (-1, 0), (0, 1), (1, 0))


def open_room() -> np.ndarray:
    grid = np.zeros((N, N), dtype=bool)
    grid[1:-1, 1:-1] = True
    return grid


def rooms() -> np.ndarray:
    """Four rooms joined by single-cell doors."""
    grid = open_room()
    grid[1:6, 5] = False
    grid[4, 5] = True
    grid[6, :] = False
    grid[6, 3] = grid[6, 8] = True
    grid[7:13, 7] = False
    grid[9, 7] = True
    return grid


def reference_search(known: np.ndarray, last_seen: np.ndarray, start, t: int, saturation: int):
    """Plain BFS over known-free cells: distances, nearest frontier, stalest cell."""
    distance = np.full(known.shape, -1)
    distance[start] = 0
    order, queue = [], deque([start])
    while queue:
        row, col = queue.popleft()
        for dr, dc in MOVES:
            r, c = row + dr, col + dc
            if 0 <= r < N and 0 <= c < N and known[r, c] == 1 and distance[r, c] < 0:
                distance[r, c] = distance[row, col] + 1
                order.append((r, c))
                queue.append((r, c))

    def is_frontier(cell):
        return any(0 <= cell[0] + dr < N and 0 <= cell[1] + dc < N and known[cell[0] + dr, cell[1] + dc] == 0
                   for dr, dc in MOVES)

    frontier = next((cell for cell in order if is_frontier(cell)), (-1, -1))
    stalest, best = (-1, -1), -1
    for cell in order:
        age = min(t - last_seen[cell], saturation) if last_seen[cell] >= 0 else saturation
        if age > best:
            stalest, best = cell, age
    return distance, frontier, stalest


def place(sim, b: int, i: int, row: int, col: int) -> None:
    """Put agent (b, i) on a cell by hand (the planners read ``history[..., 0, :]``)."""
    sim.history[b, i, 0] = torch.tensor([row, col], dtype=torch.int32)
    sim.positions[b, i] = torch.tensor([row, col], dtype=torch.int32)


@pytest.fixture(scope="module")
def room_env():
    env = make_env(load_config("piloc"), 4, world=SMALL, maps=open_room()[None], autoreset=False)
    env.reset(seed=3)
    return env


def fully_known(env) -> None:
    """Every agent's map shows the true map; every cell seen now."""
    sim = env.sim
    truth = torch.where(sim.pool[0] != 0, 1, 2).to(torch.uint8)
    sim.known[:] = truth
    sim.last_seen[:] = sim.step_count[:, None, None, None]


def test_bfs_distances_equal_a_plain_python_bfs_on_random_known_maps(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    for _ in range(7):
        room_env.step(torch.randint(0, 4, (4, 2)))
    t = int(sim.step_count[0])
    rng = np.random.default_rng(0)
    for trial in range(3):
        known = rng.choice(3, size=(4, 2, N, N), p=[0.15, 0.65, 0.2]).astype(np.uint8)
        last_seen = rng.integers(0, t + 1, size=(4, 2, N, N)).astype(np.int32)
        starts = rng.integers(0, N, size=(4, 2, 2))
        for b in range(4):
            for i in range(2):
                known[b, i, starts[b, i, 0], starts[b, i, 1]] = 1
                place(sim, b, i, *starts[b, i])
        sim.known[:] = torch.from_numpy(known)
        sim.last_seen[:] = torch.from_numpy(last_seen)
        result = GridSearch(sim).search()
        for b in range(4):
            for i in range(2):
                distance, frontier, stalest = reference_search(
                    known[b, i], last_seen[b, i], tuple(starts[b, i]), t, saturation_age(SMALL))
                assert np.array_equal(result["distance"][b, i].numpy(), distance), (trial, b, i)
                assert tuple(result["frontier"][b, i].tolist()) == frontier, (trial, b, i)
                assert tuple(result["stalest"][b, i].tolist()) == stalest, (trial, b, i)


def test_nearest_frontier_is_chosen_and_ties_go_to_bfs_order(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    fully_known(room_env)
    place(sim, 0, 0, 6, 6)
    sim.known[0, 0, 6, 1] = 0  # frontier (6, 2): 4 steps left
    sim.known[0, 0, 9, 7] = 0  # frontiers (8, 7), (9, 6)...: 3 steps away, the nearest
    place(sim, 1, 0, 6, 6)
    sim.known[1, 0, 6, 2] = 0  # frontier (6, 3), 3 steps left
    sim.known[1, 0, 6, 10] = 0  # frontier (6, 9), 3 steps right: a tie
    result = GridSearch(sim).search()
    assert result["frontier"][0, 0].tolist() == [8, 7]
    # Left is searched before right, so the tie goes left.
    assert result["frontier"][1, 0].tolist() == [6, 3]


def test_without_a_frontier_the_stalest_cell_is_chosen_nearest_first(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    for _ in range(6):
        room_env.step(torch.zeros((4, 2), dtype=torch.int64))
    fully_known(room_env)
    place(sim, 0, 0, 6, 6)
    sim.last_seen[0, 0, 6, 7] = 2  # near, but seen recently
    sim.last_seen[0, 0, 1, 6] = 0  # oldest, 5 steps away
    sim.last_seen[0, 0, 6, 3] = 0  # oldest, 3 steps away: wins
    sim.last_seen[0, 0, 12, 12] = 0  # oldest, 12 steps away
    result = GridSearch(sim).search()
    assert result["frontier"][0, 0].tolist() == [-1, -1]
    assert result["stalest"][0, 0].tolist() == [6, 3]


def test_path_actions_lead_to_the_goal_in_exactly_the_bfs_distance(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    walls = rooms()
    sim.known[:] = torch.from_numpy(np.where(walls, 1, 2).astype(np.uint8))
    free = np.argwhere(walls)
    rng = np.random.default_rng(1)
    starts = free[rng.integers(0, len(free), size=(4, 2))]
    goals = torch.from_numpy(free[rng.integers(0, len(free), size=(4, 2))].astype(np.int32))
    for b in range(4):
        for i in range(2):
            place(sim, b, i, *starts[b, i])
    search = GridSearch(sim)
    expected = np.array([[reference_search(np.where(walls, 1, 2), np.zeros((N, N)), tuple(starts[b, i]), 0, 1)[0]
                          [tuple(goals[b, i].tolist())] for i in range(2)] for b in range(4)])
    assert np.array_equal(search.search(goals=goals)["goal_distance"].numpy(), expected)
    steps = np.zeros((4, 2), dtype=int)
    for _ in range(expected.max()):
        action = search.search(goals=goals)["action"]
        moving = action >= 0
        steps += moving.numpy()
        delta = torch.tensor(MOVES, dtype=torch.int32)[action.clamp(min=0).long()] * moving[..., None]
        sim.history[:, :, 0] += delta
    assert np.array_equal(sim.history[:, :, 0].numpy(), goals.numpy()), "every agent stands on its goal"
    assert np.array_equal(steps, expected)


def test_the_hybrid_takes_over_only_after_more_than_3_repeats_and_hands_back_when_the_goal_is_reached_or_seen():
    env = make_env(load_config("piloc"), 4, world=SMALL, maps=open_room()[None], autoreset=False)
    env.reset(seed=5)
    sim = env.sim
    planner = HybridPlanner(sim, window=10, max_repeats=3)
    was_active = torch.zeros((4, 2), dtype=torch.bool)
    goals = since = None
    triggers = handbacks = 0
    for step in range(60):
        t = sim.step_count.clone()
        # Bouncing left-right and up-down gets both agents stuck.
        policy = torch.tensor([[2, 3] if step % 2 == 0 else [0, 1]] * 4, dtype=torch.int32)
        actions = planner.override(policy)
        active = planner.active()
        here = sim.history[:, :, 0]
        span = torch.clamp(t + 1, max=10)[:, None, None]
        repeats = ((sim.history[:, :, :10] == here[:, :, None]).all(-1)
                   & (torch.arange(10) < span)).sum(-1)
        started = active & ~was_active
        assert bool((repeats[started] > 3).all()), "a plan starts only after more than 3 repeats"
        assert not bool((~was_active & ~active & (repeats > 3)).any()), "a stuck agent plans"
        assert bool((actions[~active] == policy[~active]).all()), "idle agents keep the policy's action"
        triggers += int(started.sum())
        if goals is not None:
            ended = was_active & ~active
            flat = goals[..., 0] * N + goals[..., 1]
            seen = sim.last_seen.view(4, 2, -1).gather(2, flat.clamp(min=0).long()[..., None])[..., 0]
            done = (here == goals).all(-1) | (seen > since)
            assert bool(done[ended].all()), "a plan ends only when its goal is reached or seen"
            assert not bool(done[was_active & active].any()), "a plan goes on until then"
            handbacks += int(ended.sum())
        goals, since, was_active = planner.goals(), planner.search.plans[..., SINCE].clone(), active
        _, _, terminated, _, _ = env.step(actions)
        if bool(terminated.any()):
            break
    assert triggers > 0 and handbacks > 0


def test_the_hybrid_hands_back_when_its_goal_comes_into_view_before_it_is_reached(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    fully_known(room_env)
    sim.last_seen[:, :, 1, 1] = -1  # the stalest cell, far from every agent
    planner = HybridPlanner(sim, max_repeats=0)  # every agent is stuck at once
    actions = planner.override(torch.zeros((4, 2), dtype=torch.int32))
    assert (planner.goals() == torch.tensor([1, 1], dtype=torch.int32)).all()
    first_plan = torch.ones((4, 2), dtype=torch.bool)
    handed_back_at = torch.zeros((4, 2, 2), dtype=torch.int32)
    for _ in range(2 * N):
        room_env.step(actions)
        actions = planner.override(torch.zeros((4, 2), dtype=torch.int32))
        seen = sim.last_seen[:, :, 1, 1] >= 0
        # Always stuck, so an agent plans again at the call after it hands back.
        ended = first_plan & ~planner.active()
        assert torch.equal(ended, first_plan & seen), "the first plan lasts exactly until its goal is seen"
        handed_back_at[ended] = sim.history[:, :, 0][ended]
        first_plan &= ~ended
        if not bool(first_plan.any()):
            break
    assert not bool(first_plan.any())
    distance = (handed_back_at.to(torch.float32) - torch.tensor([1.0, 1.0])).norm(dim=-1)
    # Seen from afar, by the agent or by a teammate whose map it received; never reached.
    assert bool((distance > 0).all())


def test_with_goal_done_explored_a_frontier_plan_lasts_until_the_goal_borders_no_unknown_cell(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    fully_known(room_env)
    sim.known[:, :, 1, 1] = 0  # the only unknown cell: (1, 2) and (2, 1) are frontiers
    planner = HybridPlanner(sim, max_repeats=0, goal_done="explored")
    actions = planner.override(torch.zeros((4, 2), dtype=torch.int32))
    first_plan = planner.active().clone()
    assert bool(first_plan.all())
    for _ in range(2 * N):
        room_env.step(actions)
        actions = planner.override(torch.zeros((4, 2), dtype=torch.int32))
        ended = first_plan & ~planner.active()
        assert torch.equal(ended, first_plan & (sim.known[:, :, 1, 1] != 0)), "ends exactly when explored"
        first_plan &= ~ended
        if not bool(first_plan.any()):
            break
    assert not bool(first_plan.any())


def test_frontier_agents_leave_a_goal_claimed_by_a_lower_indexed_agent_in_range_to_it(room_env):
    sim = room_env.sim
    room_env.reset(seed=3)
    fully_known(room_env)
    for i in range(2):
        place(sim, 0, i, 6, 6)
    sim.known[0, :, 6, 1] = 0  # frontier (6, 2), 4 steps away
    sim.known[0, :, 6, 12] = 0  # frontier (6, 11), 5 steps away
    coordinated = FrontierPolicy(sim)
    coordinated.act()
    assert coordinated.goals()[0].tolist() == [[6, 2], [6, 11]]
    independent = FrontierPolicy(sim, claim_range=-1)
    independent.act()
    assert independent.goals()[0].tolist() == [[6, 2], [6, 2]]


def test_the_hybrid_rejects_a_window_longer_than_the_history(room_env):
    with pytest.raises(ValueError, match=r"window=11.*history_length=10"):
        HybridPlanner(room_env.sim, window=11)


def test_reset_forgets_the_plans_of_restarted_environments(room_env):
    room_env.reset(seed=3)
    planner = HybridPlanner(room_env.sim, max_repeats=0)  # every agent is stuck at once
    planner.override(torch.zeros((4, 2), dtype=torch.int32))
    assert bool(planner.active().all())
    planner.reset(torch.tensor([0, 1, 0, 1], dtype=torch.uint8))
    assert planner.active().tolist() == [[True, True], [False, False], [True, True], [False, False]]
    assert (planner.goals()[[1, 3]] == -1).all()


def test_late_frontier_leaves_the_policy_in_charge_before_its_step():
    env = make_env(load_config("piloc"), 4, world=SMALL, maps=rooms()[None], autoreset=False)
    env.reset(seed=5)
    planner = LateFrontierPlanner(env.sim, after=3)
    policy = torch.full((4, 2), 2, dtype=torch.int32)
    for t in range(3):
        assert env.sim.step_count.tolist() == [t] * 4
        assert torch.equal(planner.override(policy), policy) and not bool(planner.active().any())
        assert bool((planner.goals() == -1).all())
        env.step(policy.long())
    # From step 3 on, an agent with a frontier on its own map takes exactly the Frontier baseline's move.
    frontier = FrontierPolicy(env.sim)
    expected = frontier.act()
    chosen = planner.override(policy)
    assert bool(planner.active().all())
    assert torch.equal(chosen, expected)
    assert torch.equal(planner.goals(), frontier.goals())


def test_late_frontier_hands_a_map_without_a_frontier_back_to_the_policy(room_env):
    room_env.reset(seed=3)
    for _ in range(4):
        room_env.step(torch.zeros((4, 2), dtype=torch.int64))
    fully_known(room_env)  # nothing left to explore: Frontier would walk to the stalest cell
    room_env.sim.known[1, 0, 3, 3] = 0  # but environment 1's first agent still has a frontier
    planner = LateFrontierPlanner(room_env.sim, after=0)
    policy = torch.full((4, 2), 1, dtype=torch.int32)
    chosen = planner.override(policy)
    assert planner.active().tolist() == [[False, False], [True, False], [False, False], [False, False]]
    mask = ~planner.active()
    assert torch.equal(chosen[mask], policy[mask])
    assert planner.goals()[1, 0].tolist() != [-1, -1] and bool((planner.goals()[mask] == -1).all())


def test_late_frontier_rejects_a_step_outside_the_episode(room_env):
    with pytest.raises(ValueError, match=r"after=-1 must be a non-negative integer step"):
        LateFrontierPlanner(room_env.sim, after=-1)
    with pytest.raises(ValueError, match=r"after=1.5"):
        LateFrontierPlanner(room_env.sim, after=1.5)


def test_frontier_finds_every_target_on_a_small_map_of_rooms():
    env = make_env(load_config("piloc"), 4, world=SMALL, maps=rooms()[None], autoreset=False)
    env.reset(seed=11)
    policy = FrontierPolicy(env.sim)
    finished = torch.zeros(4, dtype=torch.bool)
    for _ in range(SMALL.max_steps):
        _, _, terminated, _, _ = env.step(torch.as_tensor(policy.act()))
        finished |= terminated
        if bool(finished.all()):
            break
    assert finished.tolist() == [True] * 4


def test_frontier_finds_more_targets_than_a_uniform_random_policy_on_dungeon_maps():
    from piloc.maps import load_dungeon

    maps = load_dungeon("test").subset(range(20))
    env = make_env(load_config("piloc"), 16, world=WorldConfig(n_agents=2, n_targets=6), maps=maps, autoreset=False)
    generator = torch.Generator().manual_seed(0)

    def targets_found(act) -> float:
        env.reset(seed=2)
        for _ in range(250):
            env.step(act())
        return env.sim.targets_found.float().mean().item()

    random = targets_found(lambda: torch.randint(0, 4, (16, 2), generator=generator))
    policy = FrontierPolicy(env.sim)
    frontier = targets_found(policy.act)
    assert frontier > random + 1.0, (frontier, random)
