"""A replay buffer for the batched environment, in the observation's own compact dtypes.

The off-policy trainers (QMIX, MASAC) learn from past transitions. The
batched env steps all ``B`` environments together, so the buffer is a
time-major ring of ``capacity`` rows, each row one env step of every
environment: row ``t`` holds the observation the actions were chosen on,
the actions, the rewards and how the step ended. The observation after row
``t`` is row ``t + 1``'s (after an episode end, that is the next episode's
first observation), so no observation is stored twice: a buffer of
successor-pairs would need twice the memory.

The one transition without a stored successor is the last step of an
episode cut by the step limit (``truncated``): its final observation went to
``info["final"]``, not into the next row. Such a transition is never
sampled; an n-step window that would run into it stops just before it and
bootstraps from its observation (which is stored, and belongs to the same
episode). That leaves out one transition per truncated episode and keeps
bootstrapping exact; a window that reaches a termination ends there and
does not bootstrap.

Why not TorchRL's ``ReplayBuffer``: its storages keep whole transitions
(with ``next`` observations, doubling the memory of the largest entries,
the uint8 maps), and its slice samplers find trajectories by scanning
episode ids; here successors are one row down by construction and validity
is a vectorised check. Sampling draws from a ``torch.Generator`` whose state
is part of :meth:`state_dict`, so a resumed run samples what it would have.

Memory: the observation's tensors (uint8 ``grid`` [U, 3, N, N], float32
``pheromone`` [U, l, l], uint8 ``state`` [4, N, N]) plus actions (uint8),
rewards (float32), two flags and the episode's targets found and step count
(int16) per environment and row; :meth:`bytes_per_agent_step` reports it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from piloc.env.batched import OBSERVATION_KEYS


@dataclass
class Batch:
    """A sample of ``K`` (row, environment) transitions with n-step targets.

    ``observation`` and ``next_observation``: dicts of [K, ...] tensors in the
    stored dtypes; ``actions`` int64 [K, U]; ``returns`` float32 [K, U]: the
    discounted reward sums of the window; ``discount`` float32 [K]: gamma^k
    for a window of k steps that did not terminate, 0 for one that did;
    ``found`` and ``steps`` (int64 [K]) of both observations, for the
    critics' scalars.
    """

    observation: dict[str, torch.Tensor]
    actions: torch.Tensor
    returns: torch.Tensor
    discount: torch.Tensor
    next_observation: dict[str, torch.Tensor]
    found: torch.Tensor
    steps: torch.Tensor
    next_found: torch.Tensor
    next_steps: torch.Tensor


class ReplayBuffer:
    """A ring of ``capacity`` env steps of a batched environment (module doc).

    Args:
        capacity: rows (env steps of all ``B`` environments) kept; the oldest
            row is overwritten first. It holds ``capacity * B * U`` agent-steps.
        observation: an observation of the env (``grid`` [B, U, 3, N, N] ...),
            which fixes shapes and dtypes.
        seed: seeds the sampler's generator.
    """

    def __init__(self, capacity: int, observation: dict[str, torch.Tensor], seed: int = 0):
        if not isinstance(capacity, int) or capacity < 2:
            raise ValueError(f"replay capacity {capacity!r} is not allowed; give an integer >= 2 (env steps)")
        self.capacity = capacity
        grid = observation["grid"]
        self.batch_size, self.n_agents = int(grid.shape[0]), int(grid.shape[1])
        B, U = self.batch_size, self.n_agents
        self.observation = {key: torch.zeros((capacity, *observation[key].shape), dtype=observation[key].dtype)
                            for key in OBSERVATION_KEYS if key in observation}
        self.actions = torch.zeros((capacity, B, U), dtype=torch.uint8)
        self.rewards = torch.zeros((capacity, B, U), dtype=torch.float32)
        self.terminated = torch.zeros((capacity, B), dtype=torch.bool)
        self.truncated = torch.zeros((capacity, B), dtype=torch.bool)
        self.found = torch.zeros((capacity, B), dtype=torch.int16)
        self.steps = torch.zeros((capacity, B), dtype=torch.int16)
        self.rows_written = 0  # rows ever added; the newest is (rows_written - 1) % capacity
        self.generator = torch.Generator().manual_seed(seed)

    # ------------------------------------------------------------------ writing
    def add(self, observation: dict[str, torch.Tensor], actions: torch.Tensor, rewards: torch.Tensor,
            terminated: torch.Tensor, truncated: torch.Tensor, found: torch.Tensor, steps: torch.Tensor) -> None:
        """Store one env step: the observation acted on (before the step), then what the step returned.

        Args:
            observation: the env's observation dict the ``actions`` were chosen on.
            actions: int [B, U] in 0..3.
            rewards: float32 [B, U].
            terminated: bool [B], whether the step ended the episode.
            truncated: bool [B], whether the step hit the time limit.
            found: int [B], the episode's targets found when ``observation`` was made.
            steps: int [B], the episode's steps taken when ``observation`` was made.
        """
        row = self.rows_written % self.capacity
        for key, stored in self.observation.items():
            stored[row].copy_(observation[key])
        self.actions[row].copy_(actions)
        self.rewards[row].copy_(rewards)
        self.terminated[row].copy_(terminated)
        self.truncated[row].copy_(truncated)
        self.found[row].copy_(found)
        self.steps[row].copy_(steps)
        self.rows_written += 1

    def __len__(self) -> int:
        """Rows held (at most ``capacity``)."""
        return min(self.rows_written, self.capacity)

    # ------------------------------------------------------------------ sampling
    def can_sample(self, n_step: int = 1) -> bool:
        """Whether some row has ``n_step`` rows after it (its window and its successor)."""
        return len(self) > n_step

    def sample(self, size: int, n_step: int = 1, gamma: float = 0.99) -> Batch:
        """``size`` transitions drawn uniformly (with replacement) from the valid ones, with n-step targets.

        A window starts at row ``t`` of environment ``b`` and runs until the
        episode terminates, ``n_step`` steps pass, or the next row is a
        truncated episode's last step; it is valid unless row ``t`` itself is
        one (module doc).
        """
        if n_step < 1:
            raise ValueError(f"n_step={n_step} is not allowed; give an integer >= 1")
        if not self.can_sample(n_step):
            raise ValueError(f"the buffer holds {len(self)} rows; sampling {n_step}-step windows needs more than "
                             f"{n_step}")
        held, oldest = len(self), self.rows_written - len(self)
        starts_available = held - n_step  # windows whose n rows and successor are all stored
        ages, envs = [], []
        needed, draws = size, 0
        while needed > 0:  # rejection sampling; invalid windows are rare (one per truncated episode)
            draws += 1
            if draws > 64:
                raise ValueError("no valid window found: every row held is a truncated episode's last step")
            age = torch.randint(starts_available, (2 * needed,), generator=self.generator)
            env = torch.randint(self.batch_size, (2 * needed,), generator=self.generator)
            keep = self._valid(oldest + age, env, n_step)
            ages.append(age[keep][:needed])
            envs.append(env[keep][:needed])
            needed -= int(ages[-1].numel())
        start = oldest + torch.cat(ages)
        env = torch.cat(envs)
        return self._window(start, env, n_step, gamma)

    def _rows(self, absolute: torch.Tensor) -> torch.Tensor:
        return absolute % self.capacity

    def _valid(self, start: torch.Tensor, env: torch.Tensor, n_step: int) -> torch.Tensor:
        """bool [K]: the window's first step has a stored successor (it is not a truncated episode's last)."""
        return ~self.truncated[self._rows(start), env]

    def _window(self, start: torch.Tensor, env: torch.Tensor, n_step: int, gamma: float) -> Batch:
        returns = torch.zeros((start.numel(), self.n_agents))
        running = torch.ones(start.numel(), dtype=torch.bool)   # the window is still collecting rewards
        ended = torch.zeros(start.numel(), dtype=torch.bool)    # it reached a termination
        length = torch.zeros(start.numel(), dtype=torch.int64)
        for k in range(n_step):
            rows = self._rows(start + k)
            if k:  # stop before a truncated episode's last step: its successor is not stored
                running &= ~self.truncated[rows, env]
            returns += (gamma ** k) * running[:, None] * self.rewards[rows, env]
            length += running
            ended |= running & self.terminated[rows, env]
            running &= ~self.terminated[rows, env]
        first, successor = self._rows(start), self._rows(start + length)
        discount = torch.where(ended, torch.zeros((), dtype=torch.float64),
                               torch.tensor(gamma, dtype=torch.float64) ** length.double()).float()
        return Batch(
            observation={key: value[first, env] for key, value in self.observation.items()},
            actions=self.actions[first, env].long(), returns=returns, discount=discount,
            next_observation={key: value[successor, env] for key, value in self.observation.items()},
            found=self.found[first, env].long(), steps=self.steps[first, env].long(),
            next_found=self.found[successor, env].long(), next_steps=self.steps[successor, env].long(),
        )

    # ------------------------------------------------------------------ size and state
    def nbytes(self) -> int:
        """Bytes of the whole ring, allocated up front."""
        tensors = [*self.observation.values(), self.actions, self.rewards, self.terminated, self.truncated,
                   self.found, self.steps]
        return sum(t.numel() * t.element_size() for t in tensors)

    def bytes_per_agent_step(self) -> float:
        return self.nbytes() / (self.capacity * self.batch_size * self.n_agents)

    def state_dict(self) -> dict:
        """Everything to continue exactly: the rows held (oldest first) and the sampler's state."""
        held = len(self)
        order = self._rows(torch.arange(self.rows_written - held, self.rows_written))
        return {
            "capacity": self.capacity, "rows_written": self.rows_written,
            # Indexing copies once; no second copy of a multi-GB ring.
            "observation": {key: value[order] for key, value in self.observation.items()},
            **{name: getattr(self, name)[order]
               for name in ("actions", "rewards", "terminated", "truncated", "found", "steps")},
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"the saved replay buffer holds {state['capacity']} rows, this one {self.capacity}; "
                             "keep train.replay_capacity when resuming")
        self.rows_written = int(state["rows_written"])
        held = len(self)
        order = self._rows(torch.arange(self.rows_written - held, self.rows_written))
        for key, value in self.observation.items():
            value[order] = state["observation"][key]
        for name in ("actions", "rewards", "terminated", "truncated", "found", "steps"):
            getattr(self, name)[order] = state[name]
        self.generator.set_state(state["generator"])
