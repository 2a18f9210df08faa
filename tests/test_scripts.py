"""The analysis scripts in scripts/ measure what they say."""

import importlib.util
import math
import pathlib

import pytest
import torch

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.eval.config import draw_scenarios, eval_config
from piloc.eval.policies import CheckpointPolicy, FrontierBaseline
from piloc.eval.runner import evaluate

SCRIPTS = pathlib.Path(__file__).resolve().parent.parent / "scripts"
OVERRIDES = ["world.max_steps=40"]


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def episode_returns(scenarios: int, seed: int) -> tuple[float, int]:
    """Frontier's summed per-agent episode returns and agent-steps, as the environment itself books them."""
    env = make_env(load_config("piloc", OVERRIDES), scenarios, split="train", autoreset=False)
    map_ids, env_seeds = draw_scenarios(seed, scenarios, env.sim.n_maps)
    policy = FrontierBaseline()
    observation = env.reset(seed=[int(s) for s in env_seeds], map_ids=map_ids)
    policy.reset(env, torch.ones(scenarios, dtype=torch.uint8))
    total, agent_steps, running = 0.0, 0, torch.ones(scenarios, dtype=torch.bool)
    while bool(running.any()):
        observation, _, terminated, truncated, info = env.step(policy.act(observation, env))
        final = info.get("final")
        if final is not None:
            for slot, b in enumerate(final["env_ids"].tolist()):
                if running[b]:
                    total += float(final["episode_return"][slot].sum())
                    agent_steps += int(final["episode_length"][slot]) * env.n_agents
        running &= ~(terminated | truncated)
    return total, agent_steps


def test_phase_rewards_split_the_episodes_rewards_by_targets_found():
    script = load_script("phase_rewards")
    groups = script.phase_rewards(FrontierBaseline(), "piloc", OVERRIDES, scenarios=6, seed=3, split="train",
                                  gamma=0.99)
    total, agent_steps = episode_returns(6, 3)
    assert sum(group["agent_steps"] for group in groups.values()) == agent_steps, "each agent-step once, none after"
    assert sum(group["reward"] * group["agent_steps"] for group in groups.values()) == pytest.approx(total, rel=1e-5)
    assert list(groups) == sorted(groups) and min(groups) == 0
    # Frontier finds targets within 40 steps, so episodes reach later phases.
    assert max(groups) >= 1


def test_conv_variants_compute_the_models_own_convolutions():
    from piloc.train.egocentric import ViewEncoder

    script = load_script("conv_variants")
    torch.manual_seed(0)
    actor, critic = (ViewEncoder(6, 21, (16, 32, 32), (2, 2, 1), 128) for _ in range(2))
    view, other = torch.rand(5, 21, 21, 6), torch.rand(5, 21, 21, 6)
    with torch.no_grad():
        reference = script.conv_stack(actor.convs, view.permute(0, 3, 1, 2))                 # [5, 32, 6, 6]
        torch.testing.assert_close(script.im2col_stack(actor.convs, view), reference.permute(0, 2, 3, 1))
        both = script.grouped_stack(actor.convs, critic.convs, torch.cat([view, other], dim=3).permute(0, 3, 1, 2))
        torch.testing.assert_close(both[:, :32], reference)
        torch.testing.assert_close(both[:, 32:], script.conv_stack(critic.convs, other.permute(0, 3, 1, 2)))


def test_train_split_sr_plays_every_file_on_the_same_fresh_scenarios_and_refuses_used_seeds():
    from piloc.train.validation import Validator

    script = load_script("train_split_sr")
    policy = str(SCRIPTS.parent / "piloc" / "policies" / "piloc.pt")
    rows = script.play([policy, policy], scenarios=6, seed=3000, overrides=OVERRIDES)
    config = load_config("piloc", OVERRIDES)
    env = make_env(config, 6, split="train", autoreset=False)
    expected = Validator(env, 6, 3000, 40).run(script.CheckpointPolicy(policy))
    assert rows[0] == rows[1] == (policy, round(expected.success_rate * 6), 6, expected.average_steps)
    for used in (1000, 2000):
        with pytest.raises(ValueError, match=f"--seed {used} drew the scenarios that chose the files"):
            script.play([policy], scenarios=6, seed=used)


def test_train_split_sr_plays_a_sharper_or_hint_moved_file_through_ensembles_averaged_policy():
    from piloc.train.validation import Validator

    script = load_script("train_split_sr")
    policy = str(SCRIPTS.parent / "piloc" / "policies" / "piloc.pt")
    plain, = script.policies_for([policy])
    assert isinstance(plain, script.CheckpointPolicy)
    sharper, = script.policies_for([policy], temperature=0.5)
    assert type(sharper).__name__ == "AveragedPolicy" and sharper.temperature == 0.5
    moved, = script.policies_for([policy], hint_offset=1.0)
    weight = float(plain.loaded.model.actor.hint_weight)
    assert float(moved.models[0].actor.hint_weight) == pytest.approx(weight + 1.0) and moved.temperature == 1.0
    # play() plays what policies_for built.
    rows = script.play([policy], scenarios=6, seed=3000, overrides=OVERRIDES, temperature=0.5)
    env = make_env(load_config("piloc", OVERRIDES), 6, split="train", autoreset=False)
    expected = Validator(env, 6, 3000, 40).run(sharper)
    assert rows == [(policy, round(expected.success_rate * 6), 6, expected.average_steps)]


EVAL_OVERRIDES = ["eval.scenarios=6", "eval.max_steps=40"]


def test_ensemble_of_one_file_is_that_file_and_overlap_counts_files_per_scenario():
    script = load_script("ensemble")
    policy = str(SCRIPTS.parent / "piloc" / "policies" / "piloc.pt")
    for greedy in (False, True):
        alone = script.failures(lambda seed: script.CheckpointPolicy(policy, greedy, seed=seed), [0, 1],
                                overrides=EVAL_OVERRIDES)
        averaged = script.failures(lambda seed: script.AveragedPolicy([policy], greedy, seed), [0, 1],
                                   overrides=EVAL_OVERRIDES)
        twice = script.failures(lambda seed: script.AveragedPolicy([policy, policy], greedy, seed), [0, 1],
                                overrides=EVAL_OVERRIDES)
        assert alone == averaged == twice, "the mean of one file's probabilities is that file's policy"
        assert alone[1] == 12
        # 40 steps are too few to find six targets everywhere: the comparison has failures to compare.
        assert 0 < len(alone[0]) <= 12
    assert script.overlap([{(0, 1), (0, 2)}, {(0, 2), (1, 5)}, {(0, 2)}]) == {1: 2, 2: 0, 3: 1}
    assert script.overlap([set(), set()]) == {1: 0, 2: 0}


def test_ensemble_averages_probabilities_and_refuses_q_values():
    script = load_script("ensemble")
    policies = SCRIPTS.parent / "piloc" / "policies"
    files = [str(policies / "piloc.pt"), str(policies / "piloc-seed2.pt")]
    env = make_env(load_config("piloc", OVERRIDES), 3, split="train", autoreset=False)
    map_ids, env_seeds = draw_scenarios(5, 3, env.sim.n_maps)
    observation = env.reset(seed=[int(s) for s in env_seeds], map_ids=map_ids)
    each = [script.AveragedPolicy([path]).probabilities(observation) for path in files]
    mean = script.AveragedPolicy(files).probabilities(observation)
    torch.testing.assert_close(mean, (each[0] + each[1]) / 2)
    torch.testing.assert_close(mean.sum(dim=-1), torch.ones(mean.shape[:-1]))
    assert not torch.equal(each[0], each[1]), "two training seeds' actors differ"
    with pytest.raises(ValueError, match="QMIX file"):
        script.AveragedPolicy([str(policies / "qmix.pt")])


def test_hint_following_plays_the_evaluators_episodes_and_measures_probabilities():
    script = load_script("hint_following")
    policies = SCRIPTS.parent / "piloc" / "policies"
    overrides = ["eval.scenarios=6", "eval.max_steps=80"]
    rows = script.hint_following(str(policies / "piloc.pt"), 1, [0, 2, 5], overrides=overrides)
    config = load_config("piloc", overrides)
    counted = evaluate(config, CheckpointPolicy(str(policies / "piloc.pt"), seed=1), eval_config(config, seed=1)).episodes
    for row in rows:
        k = row["scenario"]
        assert (row["steps"], row["success"]) == (counted["steps"][k], counted["success"][k]), \
            "the script plays the episode the evaluator counted"
        assert 0.0 <= row["early"] <= 1.0
        if row["steps"] > script.LATE_FROM:
            assert 0.0 <= row["late"] <= 1.0
        else:
            assert row["late"] is None
    assert any(row["late"] is not None for row in rows), "80 steps leave some episode running past step 60"
    with pytest.raises(ValueError, match="reads no plan hint"):
        script.hint_following(str(policies / "piloc-paper.pt"), 1, [0], overrides=overrides)


def test_ensemble_hint_offset_moves_probability_onto_the_hint_and_refuses_models_without_the_weight():
    script = load_script("ensemble")
    policies = SCRIPTS.parent / "piloc" / "policies"
    path = str(policies / "piloc.pt")
    env = make_env(load_config("piloc", OVERRIDES), 4, split="train", autoreset=False)
    map_ids, env_seeds = draw_scenarios(2, 4, env.sim.n_maps)
    observation = env.reset(seed=[int(s) for s in env_seeds], map_ids=map_ids)
    as_trained = script.AveragedPolicy([path])
    hint = as_trained.models[0].prepare(observation["grid"], observation.get("pheromone"))["hint"]   # [B, U, 4]
    assert bool((hint.sum(dim=-1) > 0).any()), "some agent has a hint to follow"
    on_hint = {}
    for offset in (-1.0, 0.0, 1.0):
        policy = script.AveragedPolicy([path], hint_offset=offset)
        weight = float(policy.models[0].actor.hint_weight)
        assert weight == pytest.approx(float(as_trained.models[0].actor.hint_weight) + offset)
        on_hint[offset] = (policy.probabilities(observation) * hint).sum(dim=-1)[hint.sum(dim=-1) > 0]
    # Never less on the hint with a larger weight (a probability of nearly 1 may round to 1 at both), less on average.
    assert bool((on_hint[-1.0] <= on_hint[0.0]).all()) and bool((on_hint[0.0] <= on_hint[1.0]).all())
    assert float(on_hint[-1.0].mean()) < float(on_hint[0.0].mean()) < float(on_hint[1.0].mean())
    torch.testing.assert_close(script.AveragedPolicy([path], hint_offset=0.0).probabilities(observation),
                               as_trained.probabilities(observation))
    with pytest.raises(ValueError, match="no learned plan-hint weight"):
        script.AveragedPolicy([str(policies / "piloc-paper.pt")], hint_offset=1.0)


def test_ensemble_temperature_sharpens_each_agents_distribution_and_refuses_a_non_positive_one():
    script = load_script("ensemble")
    path = str(SCRIPTS.parent / "piloc" / "policies" / "piloc.pt")
    env = make_env(load_config("piloc", OVERRIDES), 4, split="train", autoreset=False)
    map_ids, env_seeds = draw_scenarios(3, 4, env.sim.n_maps)
    observation = env.reset(seed=[int(s) for s in env_seeds], map_ids=map_ids)
    as_trained = script.AveragedPolicy([path]).probabilities(observation)
    torch.testing.assert_close(script.AveragedPolicy([path], temperature=1.0).probabilities(observation), as_trained)
    cooled = script.AveragedPolicy([path], temperature=0.5).probabilities(observation)
    # softmax(z / 0.5) is softmax(z) squared, renormalised; masked moves stay at 0.
    expected = as_trained ** 2 / (as_trained ** 2).sum(dim=-1, keepdim=True)
    torch.testing.assert_close(cooled, expected)
    assert bool((cooled[as_trained == 0] == 0).all())
    best = as_trained.argmax(dim=-1, keepdim=True)
    assert bool((cooled.gather(-1, best) >= as_trained.gather(-1, best) - 1e-6).all())
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="temperature must be > 0"):
            script.AveragedPolicy([path], temperature=bad)


def test_ensemble_plays_one_file_once_and_compares_it_with_frontier(monkeypatch, capsys):
    script = load_script("ensemble")
    policy = str(SCRIPTS.parent / "piloc" / "policies" / "piloc.pt")
    played = []
    real_failures = script.failures
    monkeypatch.setattr(script, "failures", lambda make, *rest: played.append(make) or real_failures(make, *rest))
    argv = ["ensemble.py", policy, "--seeds", "0", "--frontier"]
    for override in EVAL_OVERRIDES:
        argv += ["--override", override]
    monkeypatch.setattr("sys.argv", argv)
    script.main()
    out = capsys.readouterr().out
    assert len(played) == 2, "the file once, then Frontier: the average of one file is not played again"
    assert "averaged (" not in out and "the file against Frontier: pairs won / lost" in out


def test_episode_split_pools_a_comparisons_episode_files_and_splits_them_at_the_step(tmp_path, capsys):
    from piloc.eval.policies import RandomPolicy

    script = load_script("episode_split")
    config = load_config("piloc", OVERRIDES)
    settings = eval_config(config)
    settings.scenarios, settings.max_steps, settings.split = 6, 40, "train"
    played = {}
    for name, policy in (("frontier", FrontierBaseline()), ("random", RandomPolicy(seed=0))):
        for seed in (0, 1):
            settings.seed = seed
            result = evaluate(config, policy, settings)
            result.to_csv(tmp_path / "runs" / f"{name}-s{seed}" / "episodes.csv")
            played.setdefault(name, []).append(result.episodes)
    splits = {split.name: split for split in script.main([str(tmp_path), "--step", "20"])}
    assert sorted(splits) == ["frontier", "random"]
    for name, episodes in played.items():
        steps = [s for e in episodes for s in e["steps"]]
        success = [bool(s) for e in episodes for s in e["success"]]
        past = [s for s in steps if s >= 20]
        split = splits[name]
        assert (split.episodes, split.failures) == (12, success.count(False))
        assert split.average_steps == pytest.approx(sum(steps) / 12)
        assert split.solved_before == pytest.approx(sum(ok and s < 20 for s, ok in zip(steps, success)) / 12)
        if past:
            assert split.length_past == pytest.approx(sum(past) / len(past))
        else:
            assert math.isnan(split.length_past)
    assert f"| frontier | 12 | {splits['frontier'].failures} |" in capsys.readouterr().out
    only_seed_1 = script.main([str(tmp_path), "--seeds", "1", "--names", "random"])
    assert [split.episodes for split in only_seed_1] == [6]
    with pytest.raises(SystemExit):
        script.main([str(tmp_path), "--seeds", "2"])
    with pytest.raises(SystemExit):
        script.main([str(tmp_path), "--names", "qmix"])
    with pytest.raises(FileNotFoundError, match="has no runs/ folder"):
        script.episode_files(tmp_path / "runs")
