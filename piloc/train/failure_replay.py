"""Replay of failed training episodes: start some episodes again from scenarios the team failed.

Every failure the trained policy still makes on the test split is a room it
never entered, and such scenarios are rare: at the full episode limit a few
in a hundred training episodes fail. Drawing scenarios uniformly, the
trainer sees little of what it gets wrong. Like prioritised level replay
(Jiang, Grefenstette and Rocktäschel, "Prioritized Level Replay", ICML 2021),
this module sends the trainer back to those scenarios: a training episode
that ends with targets still to find, once the episode limit has reached
the curriculum's last one, is kept; a later episode start in any
environment may replay it (the same map, the same agent and target starts
and the same target walks, since a scenario is its environment's seed and
episode number, SPEC's counter-based draws). A scenario is replayed until
the team solves it or it has been replayed ``times`` times.

An environment that replays leaves its own stream of scenarios for one
episode and comes back to it where it left: the episode its auto-reset had
just drawn, discarded unplayed, is the next one it plays.

All choices are counter-based hashes of the run's seed, the choice count
and the environment, so a run with replay is as reproducible as one
without, and :meth:`FailureReplay.state_dict` goes into the checkpoint so a
resumed run is bit-identical to an uninterrupted one.
"""

from __future__ import annotations

from collections import deque

import torch

from piloc.sim import hashing


class FailureReplay:
    """Failed scenarios waiting to be replayed, and which environments replay one now.

    A scenario is ``(seed, episode number)``, what the simulator's draws hash
    (:meth:`~piloc.sim.simulator.Simulator.scenario`).

    Args:
        probability: chance that an episode start replays a waiting scenario.
        times: how many times one scenario is replayed at most.
        capacity: scenarios kept; the oldest goes when a new one arrives at a full store.
        seed: the run's seed (``train.seed``), for the draws.
        batch_size: ``B``, the trainer's environments.
    """

    def __init__(self, probability: float, times: int, capacity: int, seed: int, batch_size: int):
        self.probability, self.times, self.seed = float(probability), int(times), int(seed)
        #: (seed, episode number, replays so far) per waiting scenario.
        self.waiting: deque[tuple[int, int, int]] = deque(maxlen=int(capacity))
        #: Per environment: replays so far of the scenario it plays now (0: one of its own).
        self.playing = [0] * batch_size
        #: Per environment that replays: the scenario its own stream plays next.
        self.own = [(0, 0)] * batch_size
        self.draws = 0
        self.kept = self.replayed = self.solved = 0

    def after_step(self, env, final: dict, n_targets: int, collecting: bool) -> None:
        """Keep this step's failures and choose the next episodes of the environments that finished.

        Call right after ``env.step`` returned ``final`` (its ``info["final"]``);
        auto-reset has already started each finished environment's next episode,
        which this may replace by a replay (``env.restart``).

        Args:
            env: the trainer's :class:`~piloc.env.batched.PilocEnv` (auto-reset on).
            final: ``info["final"]``: ``env_ids`` int64 [D], ``targets_found`` int32 [D].
            n_targets: targets per episode; fewer found is a failure.
            collecting: whether failures are kept and replayed now (the trainer: once
                the episode limit is the curriculum's last).
        """
        sim = env.sim
        restart = torch.zeros(env.batch_size, dtype=torch.bool)
        for b, found in zip(final["env_ids"].tolist(), final["targets_found"].tolist()):
            # Auto-reset has started the next episode: the one that ended is the number before it.
            seed, episode = sim.scenario(b)
            replays = self.playing[b]
            if found < n_targets and collecting and replays < self.times:
                self.waiting.append((seed, episode - 1, replays))
                self.kept += replays == 0
            elif found == n_targets and replays:
                self.solved += 1
            if collecting and self.waiting and self._draw(b) < self.probability:
                chosen_seed, chosen_episode, chosen_replays = self.waiting.popleft()
                if not replays:  # keep where its own stream stands
                    self.own[b] = (seed, episode)
                sim.queue_scenario(b, chosen_seed, chosen_episode)
                self.playing[b] = chosen_replays + 1
                self.replayed += 1
                restart[b] = True
            elif replays:  # back to its own stream, at the episode auto-reset drew
                sim.queue_scenario(b, *self.own[b])
                self.playing[b] = 0
                restart[b] = True
        if bool(restart.any()):
            env.restart(restart)

    def _draw(self, b: int) -> float:
        """A uniform [0, 1) number from the run's seed, the draw count and environment ``b``."""
        self.draws += 1
        value = hashing.hash4(self.seed, self.draws, b, hashing.stream(hashing.PURPOSE_FAILURE_REPLAY))
        return value / float(1 << 32)

    def metrics(self) -> dict:
        """Counts so far, for the metrics row: scenarios kept, replays started and solved, waiting now."""
        return {"replay_kept": self.kept, "replay_started": self.replayed, "replay_solved": self.solved,
                "replay_waiting": len(self.waiting)}

    def state_dict(self) -> dict:
        return {"waiting": list(self.waiting), "playing": list(self.playing), "own": list(self.own),
                "draws": self.draws, "kept": self.kept, "replayed": self.replayed, "solved": self.solved}

    def load_state_dict(self, state: dict) -> None:
        self.waiting.clear()
        self.waiting.extend(tuple(entry) for entry in state["waiting"])
        self.playing = [int(count) for count in state["playing"]]
        self.own = [tuple(scenario) for scenario in state["own"]]
        self.draws, self.kept = int(state["draws"]), int(state["kept"])
        self.replayed, self.solved = int(state["replayed"]), int(state["solved"])
