"""train.failure_replay: failed scenarios come back whole, environments return to their own streams, runs resume exactly."""

import csv
import dataclasses

import pytest
import torch
from small_world import TINY_NET, Killed
from test_train import tiny_config

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.sim.config import WorldConfig
from piloc.train.config import TrainConfig
from piloc.train.failure_replay import FailureReplay
from piloc.train.mappo import train
from piloc.validation import ConfigError

# Real train-split maps; episodes of 4 steps end with most of the 6 targets unfound.
SHORT = WorldConfig(max_steps=4)


def dungeon_env(world, batch_size):
    return make_env(load_config("piloc"), batch_size, split="train", world=world)


def start_of(env, b: int) -> tuple:
    """What makes environment b's episode the scenario it is: its map, agent starts and target starts."""
    sim = env.sim
    return (int(sim.env_info[b, 0]), sim.positions[b].tolist(), sim.targets[b, :, :2].tolist())


def episode_starts(env, replay, episodes: int) -> list[tuple]:
    """The scenario of each of environment 0's first ``episodes`` episodes, stepping random moves."""
    generator = torch.Generator().manual_seed(0)
    env.reset(seed=7)
    starts = [start_of(env, 0)]
    while len(starts) < episodes:
        _, _, _, _, info = env.step(torch.randint(0, 4, (env.batch_size, env.n_agents), generator=generator))
        final = info.get("final")
        if final is not None:
            assert all(found < 6 for found in final["targets_found"].tolist()), "every short episode fails"
            if replay is not None:
                replay.after_step(env, final, 6, collecting=True)
            starts.append(start_of(env, 0))
    return starts


def test_a_failed_scenario_is_replayed_whole_and_the_environment_then_plays_its_own_next_episode():
    plain = episode_starts(dungeon_env(SHORT, 1), None, 4)
    assert len({str(start) for start in plain}) == 4, "each of the own stream's episodes is another scenario"
    replay = FailureReplay(probability=1.0, times=1, capacity=8, seed=1, batch_size=1)
    replayed = episode_starts(dungeon_env(SHORT, 1), replay, 7)
    # Every failure is replayed once (times=1), then the environment goes on with the
    # episode its auto-reset had drawn: own 0, replay of 0, own 1, replay of 1, ...
    assert replayed == [plain[0], plain[0], plain[1], plain[1], plain[2], plain[2], plain[3]]
    assert replay.metrics() == {"replay_kept": 3, "replay_started": 3, "replay_solved": 0, "replay_waiting": 0}


def test_a_scenario_is_replayed_at_most_times_times_and_only_while_collecting():
    plain = episode_starts(dungeon_env(SHORT, 1), None, 3)
    replay = FailureReplay(probability=1.0, times=2, capacity=8, seed=1, batch_size=1)
    starts = episode_starts(dungeon_env(SHORT, 1), replay, 7)
    assert starts == [plain[0]] * 3 + [plain[1]] * 3 + [plain[2]], "played once, then replayed twice"
    idle = FailureReplay(probability=1.0, times=2, capacity=8, seed=1, batch_size=1)
    env = dungeon_env(SHORT, 1)
    generator = torch.Generator().manual_seed(0)
    env.reset(seed=7)
    starts = [start_of(env, 0)]
    while len(starts) < 3:
        _, _, _, _, info = env.step(torch.randint(0, 4, (1, 2), generator=generator))
        if info.get("final") is not None:
            idle.after_step(env, info["final"], 6, collecting=False)
            starts.append(start_of(env, 0))
    assert starts == plain and idle.metrics()["replay_kept"] == 0, "before the curriculum's end nothing is kept"


def test_a_replay_can_go_to_another_environment_and_a_solved_replay_is_counted():
    replay = FailureReplay(probability=1.0, times=3, capacity=8, seed=1, batch_size=2)
    env = dungeon_env(SHORT, 2)
    env.reset(seed=3)
    first = start_of(env, 0)
    # Only environment 0 ends: its failure waits, and environment 0 itself takes it back.
    final = {"env_ids": torch.tensor([0]), "targets_found": torch.tensor([2], dtype=torch.int32)}
    env.sim.env_info[0, 2] += 1  # what auto-reset does to the episode count
    replay.after_step(env, final, 6, collecting=True)
    assert start_of(env, 0) == first and int(replay.playing[0]) == 1
    # Now environment 1 fails and environment 0 solves its replay: 0 goes home, 1 takes 1's failure.
    second = start_of(env, 1)
    env.sim.env_info[:, 2] += 1
    final = {"env_ids": torch.tensor([0, 1]), "targets_found": torch.tensor([6, 1], dtype=torch.int32)}
    replay.after_step(env, final, 6, collecting=True)
    assert replay.solved == 1 and int(replay.playing[0]) == 0 and int(replay.playing[1]) == 1
    assert start_of(env, 1) == second and start_of(env, 0) != first


def test_the_store_drops_its_oldest_scenario_when_full():
    replay = FailureReplay(probability=0.0, times=3, capacity=2, seed=1, batch_size=3)
    env = dungeon_env(SHORT, 3)
    env.reset(seed=3)
    env.sim.env_info[:, 2] += 1
    final = {"env_ids": torch.tensor([0, 1, 2]), "targets_found": torch.tensor([0, 0, 0], dtype=torch.int32)}
    replay.after_step(env, final, 6, collecting=True)
    seeds = [int(s) for s in env.sim.env_info[1:, 1]]
    assert [entry[0] for entry in replay.waiting] == seeds and len(replay.waiting) == 2


@pytest.mark.parametrize("value", [-0.1, 1.5])
def test_a_replay_chance_outside_0_to_1_is_refused(value):
    with pytest.raises(ConfigError, match="train.failure_replay"):
        TrainConfig(failure_replay=value).validate()


def test_the_off_policy_trainers_refuse_failure_replay():
    with pytest.raises(ConfigError, match="failure_replay=0.5 is for algo=mappo"):
        TrainConfig(algo="qmix", failure_replay=0.5).validate()


def replay_config(**changes) -> TrainConfig:
    # No curriculum: replays start at once; 12-step episodes on dungeon maps mostly fail.
    values = dict(total_env_steps=4 * 8 * 4, curriculum=False, failure_replay=0.5, network=TINY_NET)
    values.update(changes)
    return tiny_config(**values)


def test_a_run_with_replay_replays_logs_it_and_resumes_bit_identical(tmp_path):
    world = WorldConfig(max_steps=12)
    train(replay_config(), world, tmp_path / "whole", env_factory=dungeon_env)
    with open(tmp_path / "whole" / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert int(rows[-1]["replay_started"]) > 0 and int(rows[-1]["replay_kept"]) > 0

    def stop_after_two(update, _row):
        if update == 2:
            raise Killed

    with pytest.raises(Killed):
        train(replay_config(), world, tmp_path / "parts", env_factory=dungeon_env, on_update=stop_after_two)
    train(replay_config(), world, tmp_path / "parts", resume=True, env_factory=dungeon_env)
    whole = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)
    parts = torch.load(tmp_path / "parts" / "checkpoint.pt", weights_only=False)
    assert whole["failure_replay"]["draws"] > 0
    assert whole["failure_replay"]["waiting"] == parts["failure_replay"]["waiting"]
    for name, value in whole["model"].items():
        assert torch.equal(value, parts["model"][name]), f"{name} differs after kill and resume"


def test_replay_off_trains_exactly_as_before(tmp_path):
    """Replay at 0 draws nothing, so a run is the run it was without the option."""
    world = WorldConfig(max_steps=12)
    train(replay_config(failure_replay=0.0), world, tmp_path / "off", env_factory=dungeon_env)
    checkpoint = torch.load(tmp_path / "off" / "checkpoint.pt", weights_only=False)
    assert "failure_replay" not in checkpoint
    with open(tmp_path / "off" / "metrics.csv") as handle:
        assert all(row["replay_started"] == "" for row in csv.DictReader(handle))


def test_a_run_without_replay_cannot_resume_with_it(tmp_path):
    world = WorldConfig(max_steps=12)
    train(replay_config(failure_replay=0.0, total_env_steps=4 * 8), world, tmp_path, env_factory=dungeon_env)
    with pytest.raises(ValueError, match=r"train.failure_replay: 0.0 -> 0.5"):
        train(dataclasses.replace(replay_config(), total_env_steps=4 * 8 * 2), world, tmp_path, resume=True,
              env_factory=dungeon_env)


def test_a_run_folder_from_before_failure_replay_still_resumes(tmp_path):
    """config.yaml files written before the option lack its keys: they ran without replay, which resuming keeps."""
    world = WorldConfig(max_steps=12)
    off = replay_config(failure_replay=0.0, total_env_steps=4 * 8)
    train(off, world, tmp_path, env_factory=dungeon_env)
    config = tmp_path / "config.yaml"
    lines = config.read_text().splitlines(keepends=True)
    kept = [line for line in lines if not line.lstrip().startswith("failure_replay")]
    assert len(lines) - len(kept) == 3
    config.write_text("".join(kept))
    row = train(dataclasses.replace(off, total_env_steps=4 * 8 * 2), world, tmp_path, resume=True,
                env_factory=dungeon_env)
    assert row["update"] == 2
    with pytest.raises(ValueError, match=r"train.failure_replay: 0.0 -> 0.5"):
        train(dataclasses.replace(off, failure_replay=0.5, total_env_steps=4 * 8 * 3), world, tmp_path, resume=True,
              env_factory=dungeon_env)
