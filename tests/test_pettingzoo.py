"""The PettingZoo parallel wrapper: API conformance, seeding, validation, episode end."""

import warnings

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test, parallel_seed_test

from piloc.env.pettingzoo import PilocParallelEnv
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig

# The default world shape (shared compiled kernels); short episodes so that
# tests cross episode ends quickly.
MAX_STEPS = 30


@pytest.fixture(scope="module")
def maps():
    return load_dungeon("test").grids[:16]


def make_env(maps, **overrides):
    return PilocParallelEnv(WorldConfig(max_steps=MAX_STEPS, **overrides), maps)


@pytest.fixture(scope="module")
def env(maps):
    return make_env(maps)


@pytest.fixture(scope="module")
def twin(maps):
    """A second env of the same world, to compare against ``env``."""
    return make_env(maps)


def test_parallel_api_test_passes(env):
    with warnings.catch_warnings():
        # PettingZoo's checker warns for API slips; make them failures here.
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=2 * MAX_STEPS)


def test_pettingzoo_parallel_seed_test_passes(env, twin):
    pair = iter((env, twin))
    parallel_seed_test(lambda: next(pair), num_cycles=MAX_STEPS)


def rollout(env, seed: int, steps: int) -> list:
    """Everything env returns over ``steps`` steps of seeded random actions,
    re-resetting with seeds derived from ``seed`` when an episode ends."""
    actions = np.random.default_rng(1234).integers(0, 4, size=(steps, len(env.possible_agents)))
    episode = 0
    obs, _ = env.reset(seed=seed)
    record = [obs]
    for step in range(steps):
        if not env.agents:
            episode += 1
            obs, _ = env.reset(seed=seed * 1000 + episode)
            record.append(obs)
        record.append(env.step(dict(zip(env.agents, actions[step].tolist())))[:4])
    assert episode >= steps // MAX_STEPS - 1, "the rollout should cross episode ends"
    return record


def assert_same(a, b, path="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), f"keys differ at {path}"
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), f"lengths differ at {path}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), f"arrays differ at {path}"
    else:
        assert a == b, f"values differ at {path}: {a!r} != {b!r}"


def test_same_seed_and_actions_give_identical_300_step_rollouts(env, twin):
    assert_same(rollout(env, 7, 300), rollout(twin, 7, 300))


def test_different_seeds_give_different_rollouts(env):
    first, second = rollout(env, 7, 2 * MAX_STEPS), rollout(env, 8, 2 * MAX_STEPS)
    with pytest.raises(AssertionError):
        assert_same(first, second)


def test_reset_without_seed_continues_a_deterministic_sequence(env, twin):
    other = twin
    for e in (env, other):
        e.reset(seed=3)
    for _ in range(3):
        assert_same(env.reset()[0], other.reset()[0])
    # ... and it does not replay the seeded episode.
    fresh = env.reset(seed=3)[0]
    with pytest.raises(AssertionError):
        assert_same(fresh, env.reset()[0])


def test_observations_and_state_match_their_spaces(env):
    obs, _ = env.reset(seed=0)
    for _ in range(MAX_STEPS // 2):
        obs = env.step({agent: 3 for agent in env.agents})[0]
    for agent in env.possible_agents:
        space = env.observation_space(agent)
        for key in ("grid", "pheromone"):
            assert obs[agent][key].shape == space[key].shape
            assert obs[agent][key].dtype == space[key].dtype
        assert space.contains(obs[agent])
        assert env.action_space(agent).n == 4
    state = env.state()
    assert state.shape == env.state_space.shape and state.dtype == env.state_space.dtype
    assert env.state_space.contains(state)


def test_observations_are_copies_not_live_buffers(env):
    obs, _ = env.reset(seed=0)
    kept = obs["agent_0"]["grid"].copy()
    env.step({agent: 0 for agent in env.agents})
    assert np.array_equal(obs["agent_0"]["grid"], kept)


def test_action_out_of_range_is_a_value_error_naming_the_agent(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_1.*0..3"):
        env.step({"agent_0": 0, "agent_1": 4})


def test_non_integer_action_is_a_value_error_naming_the_agent(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_0.*integer"):
        env.step({"agent_0": 1.5, "agent_1": 0})


def test_missing_action_is_a_value_error_naming_the_agent(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no action for agent_1"):
        env.step({"agent_0": 0})


def test_unknown_agent_is_a_value_error_naming_it(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown agent 'agent_9'"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_9": 0})


def test_agents_list_empties_at_episode_end(env):
    env.reset(seed=0)
    assert env.agents == env.possible_agents
    for step in range(1, MAX_STEPS + 1):
        _, _, terminations, truncations, infos = env.step({agent: 0 for agent in env.agents})
        if not env.agents:
            break
    assert env.agents == []
    assert all(terminations.values()) or all(truncations.values())
    assert infos["agent_0"]["episode_length"] == step
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step({})


def test_map_id_option_plays_that_map(env):
    env.reset(seed=0, options={"map_id": 5})
    assert int(env.piloc_env.sim.env_info[0, 0]) == 5


def test_render_returns_an_rgb_frame_in_rgb_array_mode(env):
    env.render_mode = "rgb_array"
    try:
        env.reset(seed=0)
        image = env.render()
    finally:
        env.render_mode = None
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3


def test_negative_seed_is_a_value_error_saying_what_is_allowed(env):
    with pytest.raises(ValueError, match=r"seed=-1 is not allowed; give an int in 0..2\*\*64-1 or None"):
        env.reset(seed=-1)


def test_pheromone_ablation_drops_the_window_from_spaces_and_observations(maps):
    ablated = make_env(maps, pheromone_observation=False)
    obs, _ = ablated.reset(seed=0)
    obs = ablated.step({agent: 0 for agent in ablated.agents})[0]
    for agent in ablated.possible_agents:
        assert sorted(ablated.observation_space(agent).keys()) == ["action_mask", "grid"]
        assert sorted(obs[agent]) == ["action_mask", "grid"]
        assert ablated.observation_space(agent).contains(obs[agent])


def test_the_action_mask_refuses_exactly_the_moves_into_known_walls_or_off_the_grid(env):
    from piloc.sim.kernels import CODE_OBSTACLE, MOVE_COLS, MOVE_ROWS

    obs, _ = env.reset(seed=3)
    refused = 0
    for _ in range(MAX_STEPS - 1):
        for i, agent in enumerate(env.agents):
            grid, mask = obs[agent]["grid"], obs[agent]["action_mask"]
            assert mask.dtype == np.int8 and mask.shape == (4,)
            row, col = map(int, np.unravel_index(grid[2].argmax(), grid[2].shape))
            n = grid.shape[-1]
            for move in range(4):
                r, c = row + MOVE_ROWS[move], col + MOVE_COLS[move]
                blocked = not (0 <= r < n and 0 <= c < n) or grid[0, r, c] == CODE_OBSTACLE
                assert mask[move] == (0 if blocked else 1), (agent, move)
                refused += blocked
        obs = env.step({agent: (i + _) % 4 for i, agent in enumerate(env.agents)})[0]
    assert refused > 0, "the walk met walls, so the mask refused some moves"


def test_infos_hold_the_same_keys_from_reset_to_the_episode_end(env):
    _, infos = env.reset(seed=1)
    keys = {agent: set(info) for agent, info in infos.items()}
    assert keys["agent_0"] == {"targets_found", "episode_return", "episode_length"}
    returns = dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        _, rewards, _, _, infos = env.step({agent: 1 for agent in env.agents})
        for agent, info in infos.items():
            assert set(info) == keys[agent]
            returns[agent] += rewards[agent]
            assert info["episode_return"] == pytest.approx(returns[agent], abs=1e-4)
    assert all(info["episode_length"] == MAX_STEPS for info in infos.values())


def test_the_goal_hint_is_in_spaces_and_observations_when_the_env_plans_it(maps):
    from piloc.config import load_config
    from piloc.env.build import make_env as make_batched

    hinted = PilocParallelEnv(WorldConfig(max_steps=MAX_STEPS), maps, goal_hint=True)
    twin = make_batched(load_config("piloc"), 1, autoreset=False, maps=maps, world=WorldConfig(max_steps=MAX_STEPS),
                        goal_hint=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(hinted, num_cycles=MAX_STEPS)
    obs, _ = hinted.reset(seed=3)
    batched = twin.reset(seed=3)
    for t in range(MAX_STEPS):
        for i, agent in enumerate(hinted.agents):
            assert hinted.observation_space(agent).contains(obs[agent])
            np.testing.assert_array_equal(obs[agent]["goal_hint"], batched["goal_hint"][0, i].numpy())
        # Follow the hint (an agent without a goal moves left): both envs stay in step.
        moves = {agent: int(np.argmax(obs[agent]["goal_hint"])) for agent in hinted.agents}
        obs, _, terminated, truncated, _ = hinted.step(moves)
        batched = twin.step(torch.tensor([[moves[a] for a in sorted(moves)]]))[0]
        if not hinted.agents:
            break
    assert t > 5, "the episode ran long enough to compare hints over several steps"
    assert "goal_hint" not in make_env(maps).observation_space("agent_0").keys()
