"""The replay buffer: compact storage, successors one row down, n-step targets, exact state round-trip."""

import pytest
import torch

from piloc.train.replay import ReplayBuffer

B, U, N = 3, 2, 8


def observation(value: int) -> dict:
    """An observation whose every entry holds ``value``, so a sample shows which row it came from."""
    return {"grid": torch.full((B, U, 3, N, N), value, dtype=torch.uint8),
            "pheromone": torch.full((B, U, 5, 5), float(value)),
            "state": torch.full((B, 4, N, N), value, dtype=torch.uint8)}


def fill(buffer: ReplayBuffer, rows: int, terminated_at=(), truncated_at=()) -> None:
    """Rows 0..rows-1: observation value t, reward t for agent 0 and 10 t for agent 1."""
    for t in range(rows):
        buffer.add(observation(t), torch.full((B, U), t % 4), torch.tensor([[t, 10.0 * t]] * B),
                   torch.full((B,), t in terminated_at), torch.full((B,), t in truncated_at),
                   torch.full((B,), t), torch.full((B,), t))


def test_the_buffer_keeps_the_observations_own_dtypes():
    buffer = ReplayBuffer(10, observation(0))
    assert buffer.observation["grid"].dtype == torch.uint8 and buffer.observation["state"].dtype == torch.uint8
    assert buffer.actions.dtype == torch.uint8
    grid, pheromone, state = 3 * N * N, 4 * 25, 4 * N * N  # bytes per agent, per agent, per env
    expected = grid + pheromone + state / U + 1 + 4 + (2 + 2 * 2) / U
    assert buffer.bytes_per_agent_step() == pytest.approx(expected)


def test_a_one_step_sample_pairs_each_row_with_the_next():
    buffer = ReplayBuffer(20, observation(0))
    fill(buffer, 12)
    batch = buffer.sample(200, n_step=1, gamma=0.9)
    t = batch.observation["grid"][:, 0, 0, 0, 0].long()
    assert bool((batch.next_observation["grid"][:, 0, 0, 0, 0].long() == t + 1).all())
    assert bool((batch.returns[:, 0] == t.float()).all()) and bool((batch.returns[:, 1] == 10 * t.float()).all())
    assert torch.allclose(batch.discount, torch.full((200,), 0.9))
    assert bool((batch.actions[:, 0] == t % 4).all()) and int(t.max()) <= 10  # row 11 has no successor yet


def test_n_step_windows_stop_at_termination_and_before_a_truncated_last_step():
    buffer = ReplayBuffer(30, observation(0))
    fill(buffer, 20, terminated_at={5}, truncated_at={12})
    batch = buffer.sample(3000, n_step=3, gamma=0.5)
    t = batch.observation["grid"][:, 0, 0, 0, 0].long()
    assert not bool((t == 12).any()), "the truncated episode's last step has no stored successor: never drawn"
    for start in (3, 4, 5):  # windows that reach the termination at row 5 end there and do not bootstrap
        rows = t == start
        assert bool(rows.any())
        expected = sum(0.5 ** k * r for k, r in enumerate(range(start, 6)))
        assert torch.allclose(batch.returns[rows, 0], torch.tensor(float(expected)))
        assert bool((batch.discount[rows] == 0).all())
    for start, length in ((10, 2), (11, 1)):  # they stop before row 12 and bootstrap from its observation
        rows = t == start
        assert bool(rows.any())
        expected = sum(0.5 ** k * r for k, r in enumerate(range(start, start + length)))
        assert torch.allclose(batch.returns[rows, 0], torch.tensor(float(expected)))
        assert torch.allclose(batch.discount[rows], torch.tensor(0.5 ** length))
        assert bool((batch.next_observation["grid"][rows, 0, 0, 0, 0] == 12).all())
    rows = t == 0
    assert torch.allclose(batch.returns[rows, 0], torch.tensor(0 + 0.5 * 1 + 0.25 * 2))
    assert torch.allclose(batch.discount[rows], torch.tensor(0.125))
    assert bool((batch.next_observation["grid"][rows, 0, 0, 0, 0] == 3).all())


def test_the_ring_overwrites_the_oldest_rows():
    buffer = ReplayBuffer(5, observation(0))
    fill(buffer, 9)
    assert len(buffer) == 5
    t = buffer.sample(500).observation["grid"][:, 0, 0, 0, 0].long()
    assert set(t.tolist()) == {4, 5, 6, 7}


def test_a_saved_and_loaded_buffer_samples_exactly_what_the_original_would():
    buffer = ReplayBuffer(7, observation(0), seed=3)
    fill(buffer, 11, terminated_at={8})
    buffer.sample(16, n_step=2)
    state = buffer.state_dict()
    restored = ReplayBuffer(7, observation(0), seed=99)
    restored.load_state_dict(state)
    a, b = buffer.sample(64, n_step=2), restored.sample(64, n_step=2)
    for key in a.observation:
        assert torch.equal(a.observation[key], b.observation[key])
        assert torch.equal(a.next_observation[key], b.next_observation[key])
    assert torch.equal(a.returns, b.returns) and torch.equal(a.discount, b.discount)
    with pytest.raises(ValueError, match="replay_capacity"):
        ReplayBuffer(8, observation(0)).load_state_dict(state)


def test_bad_settings_are_refused_with_what_is_allowed():
    with pytest.raises(ValueError, match=">= 2"):
        ReplayBuffer(1, observation(0))
    buffer = ReplayBuffer(4, observation(0))
    fill(buffer, 2)
    with pytest.raises(ValueError, match="needs more than 2"):
        buffer.sample(4, n_step=2)
    fill(buffer, 4, truncated_at={0, 1, 2, 3})
    with pytest.raises(ValueError, match="no valid window"):
        buffer.sample(4, n_step=1)
