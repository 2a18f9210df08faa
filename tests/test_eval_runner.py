"""The evaluation runner, policies and commands on a tiny budget (8 scenarios, 30 steps)."""

import argparse
import json
import re
import sys
import types
from pathlib import Path

import pytest
import torch

from piloc.config import ConfigError, load_config
from piloc.eval import EvalResult, draw_scenarios, eval_config, evaluate, make_policy
from piloc.eval.metrics import compute_metrics
from piloc.eval.policies import POLICIES, CheckpointPolicy, Policy
from piloc.eval.runner import read_episodes_csv

TINY = {"scenarios": 8, "max_steps": 30}
ROOT = Path(__file__).resolve().parent.parent


def tiny(**values):
    return eval_config(load_config("piloc"), **{**TINY, **values})


@pytest.fixture(scope="module")
def config():
    return load_config("piloc")


@pytest.fixture(scope="module")
def results(config):
    """One evaluation per (policy, fallback), shared by the tests below."""
    return {(policy, fallback): evaluate(config, make_policy(policy), tiny(fallback=fallback))
            for policy in ("random", "frontier") for fallback in ("none", "hybrid")}


def parser():
    from piloc.cli import eval as cli

    top = argparse.ArgumentParser(prog="piloc")
    cli.add_commands(top.add_subparsers(dest="command"))
    return top


# ------------------------------------------------------------- scenario draw
def test_scenario_draw_is_fixed_by_the_seed():
    maps, seeds = draw_scenarios(0, 250, 5218)
    again_maps, again_seeds = draw_scenarios(0, 250, 5218)
    assert (maps == again_maps).all() and (seeds == again_seeds).all()
    assert len(set(maps.tolist())) == 250, "250 distinct test maps"
    other, _ = draw_scenarios(1, 250, 5218)
    assert (other != maps).any()


def test_a_smaller_draw_is_a_prefix_of_a_larger_one():
    maps, seeds = draw_scenarios(3, 250, 5218)
    few_maps, few_seeds = draw_scenarios(3, 8, 5218)
    assert (maps[:8] == few_maps).all() and (seeds[:8] == few_seeds).all()


def test_more_scenarios_than_maps_use_every_map_before_repeating():
    maps, _ = draw_scenarios(0, 7, 3)
    assert sorted(maps[:3].tolist()) == [0, 1, 2] and sorted(maps[3:6].tolist()) == [0, 1, 2]


# ----------------------------------------------------------------- settings
def test_eval_config_defaults_are_the_protocol():
    settings = eval_config()
    assert (settings.scenarios, settings.n_agents, settings.n_targets, settings.max_steps) == (250, 2, 6, 250)
    assert (settings.seed, settings.split, settings.confidence) == (0, "test", 0.95)
    assert settings.batch == 250


def test_eval_settings_come_from_the_config_eval_section():
    settings = eval_config(load_config("piloc", ["eval.scenarios=12", "eval.fallback=hybrid"]))
    assert settings.scenarios == 12 and settings.fallback == "hybrid"


def test_a_misspelled_eval_key_suggests_the_right_one():
    with pytest.raises(ConfigError, match="did you mean 'scenarios'"):
        eval_config(load_config("piloc", ["eval.scenaros=12"]))


def test_an_out_of_range_eval_value_names_the_key():
    with pytest.raises(ValueError, match="eval.confidence"):
        eval_config(confidence=1.5)


# ------------------------------------------------------------------- runner
@pytest.mark.parametrize("policy", ["random", "frontier"])
@pytest.mark.parametrize("fallback", ["none", "hybrid"])
def test_every_scenario_ends_by_success_or_the_step_limit(results, policy, fallback):
    episodes = results[(policy, fallback)].episodes
    assert len(episodes["success"]) == 8
    for success, steps, found in zip(episodes["success"], episodes["steps"], episodes["targets_found"]):
        assert success == (found == 6)
        assert 1 <= steps <= 30
        assert success or steps == 30


def test_results_record_the_scenario_draw(results):
    result = results[("random", "none")]
    maps, seeds = draw_scenarios(0, 8, 5218)
    assert result.map_ids == maps.tolist() and result.env_seeds == seeds.tolist()
    assert result.episodes["scenario"] == list(range(8))
    assert all(name.startswith("dungeon/test/") for name in result.map_names)


def test_without_a_fallback_planner_no_agent_step_is_driven_by_it(results):
    for policy in ("random", "frontier"):
        assert results[(policy, "none")].fallback_share == 0.0
        assert sum(results[(policy, "none")].episodes["fallback_steps"]) == 0


def test_the_hybrid_fallback_takes_over_stuck_random_agents(results):
    result = results[("random", "hybrid")]
    assert 0.0 < result.fallback_share < 1.0
    episodes = result.episodes
    assert result.fallback_share == pytest.approx(sum(episodes["fallback_steps"]) / sum(episodes["agent_steps"]))


def test_agent_steps_count_each_agent_until_its_episode_ends(results):
    episodes = results[("frontier", "none")].episodes
    assert episodes["agent_steps"] == [2 * steps for steps in episodes["steps"]]


def test_frontier_finds_more_targets_than_random(results):
    assert results[("frontier", "none")]["ANTO"].value > results[("random", "none")]["ANTO"].value


SHIPPED = str(ROOT / "piloc" / "policies" / "piloc.pt")


def test_results_do_not_depend_on_the_batch_size(config, results):
    for policy in ("random", "frontier"):
        batched = evaluate(config, make_policy(policy), tiny(batch_size=3))
        assert batched.episodes == results[(policy, "none")].episodes


def test_a_sampled_checkpoint_plays_the_same_episodes_in_any_batch(config):
    """Its draws hash each environment's seed and step, not the batch's position in one generator."""
    whole = evaluate(config, make_policy("checkpoint", SHIPPED), tiny())
    batched = evaluate(config, make_policy("checkpoint", SHIPPED), tiny(batch_size=3))
    assert batched.episodes == whole.episodes
    other_seed = evaluate(config, make_policy("checkpoint", SHIPPED, seed=1), tiny(seed=0))
    # Returns, not step counts: a confident policy's 30-step episodes often all run to the limit.
    assert other_seed.episodes["mean_return"] != whole.episodes["mean_return"], \
        "the policy seed picks the sampling stream"


def test_inverse_cdf_sampling_follows_the_distribution_and_skips_masked_moves():
    from piloc.train.policy import inverse_cdf_sample

    probabilities = torch.tensor([[0.5, 0.0, 0.25, 0.25], [0.0, 0.0, 0.0, 1.0]])
    n = 4000
    draws = ((torch.arange(n, dtype=torch.float64) + 0.5) / n)[:, None].expand(n, 2)
    picked = inverse_cdf_sample(probabilities.expand(n, 2, 4), draws)
    counts = torch.stack([torch.bincount(picked[:, row], minlength=4) for row in range(2)]).double() / n
    assert torch.allclose(counts, probabilities.double(), atol=1 / n)
    edge = inverse_cdf_sample(probabilities, torch.full((2,), 1 - 2.0**-32, dtype=torch.float64))
    assert edge.tolist() == [3, 3], "a draw next to 1 still lands on a move of positive probability"


def test_json_and_csv_hold_the_same_episodes_and_metrics(results, tmp_path):
    result = results[("random", "hybrid")]
    json_path, csv_path = result.to_json(tmp_path / "results.json"), result.to_csv(tmp_path / "episodes.csv")

    def refuse(constant):
        raise AssertionError(f"non-standard JSON constant {constant}")

    payload = json.loads(json_path.read_text(), parse_constant=refuse)
    assert payload["env_seeds"] == result.env_seeds and payload["map_ids"] == result.map_ids
    assert payload["eval"]["fallback"] == "hybrid"
    episodes = read_episodes_csv(csv_path)
    assert episodes["steps"] == result.episodes["steps"]
    assert episodes["success"] == result.episodes["success"]
    back = EvalResult.from_json(json_path)
    assert back.episodes == result.episodes
    recomputed = compute_metrics(back.records(), 30, n_targets=6)
    for name in ("SR", "AS", "ANTO", "messages"):
        assert recomputed[name] == result.metrics[name] == back.metrics[name]


def test_the_table_lists_every_metric(results):
    table = results[("frontier", "hybrid")].table()
    for name in ("SR", "AS", "SV", "ANTO", "messages", "bytes", "fallback"):
        assert f"\n{name}" in table


# ----------------------------------------------------------------- policies
def test_builtin_policies_follow_the_policy_protocol():
    assert set(POLICIES) == {"random", "frontier", "omniscient", "checkpoint"}
    for name in ("random", "frontier", "omniscient"):
        assert isinstance(make_policy(name), Policy), name


def test_checkpoint_policy_needs_a_path():
    with pytest.raises(ValueError, match="--checkpoint"):
        make_policy("checkpoint")


def test_checkpoint_policy_explains_a_missing_loader(tmp_path, monkeypatch):
    path = tmp_path / "policy.pt"
    path.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "piloc.train.policy", None)
    with pytest.raises(RuntimeError, match="load_policy is not available"):
        CheckpointPolicy(str(path))


class ConstantPolicy:
    """Stands in for the trainer's loaded policy: always moves right."""

    def __init__(self):
        self.calls, self.devices = [], []

    def act(self, observation, deterministic):
        self.calls.append(deterministic)
        grid = observation["grid"]
        return torch.full(grid.shape[:2], 2, dtype=torch.int64)


@pytest.fixture
def fake_loader(monkeypatch):
    loaded = ConstantPolicy()
    module = types.ModuleType("piloc.train.policy")
    def load_policy(path, device="cpu"):
        loaded.devices.append(device)
        return loaded

    module.load_policy = load_policy
    monkeypatch.setitem(sys.modules, "piloc.train.policy", module)
    return loaded


def test_a_checkpoint_policy_is_driven_through_load_policy(config, tmp_path, fake_loader):
    path = tmp_path / "piloc.pt"
    path.write_bytes(b"")
    result = evaluate(config, make_policy("checkpoint", str(path)), tiny(scenarios=2, max_steps=5))
    assert result.policy == "piloc"
    assert fake_loader.calls and not any(fake_loader.calls), "sampled actions by default, as the paper's actor"
    assert fake_loader.devices == ["cpu"], "the network computes on eval.device, the CPU by default"


# ----------------------------------------------------------------- commands
def test_eval_command_prints_the_table_and_writes_results(tmp_path, capsys):
    args = parser().parse_args(["eval", "piloc", "world.view_radius=4", "--policy", "random", "--scenarios", "3",
                                "--max-steps", "10", "--out", str(tmp_path)])
    assert args.handler(args) == 0
    assert "SR" in capsys.readouterr().out
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["config"]["world"]["view_radius"] == 4.0
    assert len(read_episodes_csv(tmp_path / "episodes.csv")["steps"]) == 3


def test_eval_command_rejects_a_stray_positional(tmp_path):
    args = parser().parse_args(["eval", "piloc", "oops"])
    with pytest.raises(ValueError, match="key=value"):
        args.handler(args)


@pytest.mark.parametrize("override, instead", [("world.n_targets=3", "eval.n_targets=N"),
                                               ("world.n_agents=3", "--agents N"),
                                               ("world.max_steps=99", "--max-steps N")])
def test_eval_command_refuses_a_world_setting_the_protocol_replaces(override, instead):
    args = parser().parse_args(["eval", "piloc", override, "--policy", "random", "--scenarios", "2"])
    with pytest.raises(ValueError, match=re.escape(instead)) as error:
        args.handler(args)
    assert override in str(error.value) and "no effect" in str(error.value)


def test_render_writes_the_same_episode_the_evaluation_played(config, results, tmp_path):
    from piloc.cli.eval import record_scenario

    frames, summary = record_scenario(config, make_policy("frontier"), tiny(), scenario=5, scale=2)
    episodes = results[("frontier", "none")].episodes
    assert summary["steps"] == episodes["steps"][5] and summary["map_id"] == episodes["map_id"][5]
    assert summary["targets_found"] == episodes["targets_found"][5]
    assert len(frames) == summary["steps"] + 1
    sampled = evaluate(config, make_policy("checkpoint", SHIPPED), tiny()).episodes
    for scenario in (2, 5):  # a sampled checkpoint policy too: the render is the counted episode
        _, summary = record_scenario(config, make_policy("checkpoint", SHIPPED), tiny(), scenario=scenario, scale=2)
        assert (summary["steps"], summary["targets_found"]) == (sampled["steps"][scenario],
                                                                 sampled["targets_found"][scenario])

    args = parser().parse_args(["render", "--policy", "random", "--max-steps", "5", "--scale", "2",
                                "--out", str(tmp_path / "episode.gif")])
    assert args.handler(args) == 0
    from PIL import Image

    with Image.open(tmp_path / "episode.gif") as gif:
        assert gif.n_frames == 6
