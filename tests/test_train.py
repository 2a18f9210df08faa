"""The MAPPO trainer: run folder, exact resume, NaN guard, curriculum, GAE, IPPO switch, learning."""

import csv
import math

import pytest
import torch
from small_world import MAPS, TINY_NET, WORLD, mean_return, straight_and_resumed, tiny_env

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.train import mappo
from piloc.train.config import (
    NetworkConfig,
    PaperModelConfig,
    TrainConfig,
)
from piloc.train.mappo import Curriculum, TrainingDiverged, compute_gae, train
from piloc.train.network import ActorCritic
from piloc.train.policy import load_model, load_policy

TINY_PAPER_NET = NetworkConfig(model="paper", action_mask=False, critic_scalars=False,
                               paper=PaperModelConfig(patch=2, conv_channels=(8, 8), mixed_channels=8,
                                                      mixed_positions=4, pheromone_channels=(4, 4),
                                                      pheromone_positions=4, hidden=32))


def paper_network(critic_input="state", **widths) -> NetworkConfig:
    """The paper's network as the paper has it: no action mask, a maps-only critic."""
    return NetworkConfig(model="paper", action_mask=False, critic_scalars=False, critic_input=critic_input,
                         paper=PaperModelConfig(**widths))


def tiny_config(**changes) -> TrainConfig:
    values = dict(total_env_steps=4 * 8 * 4, num_envs=4, rollout_length=8, epochs=2, minibatches=2,
                  checkpoint_every=1, progress=False, torch_threads=1, network=TINY_NET, validate_every=0,
                  curriculum_start=4, curriculum_increment=4, curriculum_max=12, curriculum_patience=3)
    values.update(changes)
    return TrainConfig(**values)


def test_a_smoke_run_writes_config_metrics_checkpoint_and_tensorboard(tmp_path):
    row = train(tiny_config(), WORLD, tmp_path / "run", env_factory=tiny_env)
    run = tmp_path / "run"
    assert (run / "config.yaml").read_text().startswith("train:")
    with open(run / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    assert row["update"] == 4 and row["agent_steps"] == 4 * 8 * 4 * 2
    assert list((run / "tb").glob("events.out.tfevents.*"))
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=False)
    assert checkpoint["update"] == 4
    assert {"model", "optimizer", "value_norm", "curriculum", "env", "rng"} <= set(checkpoint)
    assert [group["fused"] for group in checkpoint["optimizer"]["param_groups"]] == [True, True], \
        "the actor's and the critic's Adam take the fused step (piloc/train/optim.py)"
    assert not list(run.glob(".*.tmp")), "the atomic write leaves no temporary file"
    from piloc.train.checkpoints import load_verified

    assert load_verified(run / "policy.pt")["network"]["update"] == 4, "policy.pt records the update it was saved at"
    policy = load_policy(run / "policy.pt")
    observation = tiny_env(WORLD, 3).reset(seed=0)
    actions = policy.act(observation, deterministic=True)
    assert actions.shape == (3, 2) and actions.dtype == torch.int64
    assert torch.equal(actions, policy.act(observation, deterministic=True))


def test_a_finished_run_folder_is_not_overwritten_without_resume(tmp_path):
    train(tiny_config(total_env_steps=32), WORLD, tmp_path, env_factory=tiny_env)
    with pytest.raises(FileExistsError, match="resume"):
        train(tiny_config(total_env_steps=32), WORLD, tmp_path, env_factory=tiny_env)


def test_resuming_after_a_kill_gives_identical_weights(tmp_path):
    config = tiny_config(total_env_steps=4 * 8 * 6)
    straight, resumed = straight_and_resumed(config, tmp_path, tiny_env)
    assert resumed["update"] == straight["update"] == 6
    assert straight["curriculum"]["limit"] > config.curriculum_start, "the curriculum moved during the test"
    for name, weight in straight["model"].items():
        assert torch.equal(weight, resumed["model"][name]), name
    for name, tensor in straight["env"]["sim"].items():
        assert torch.equal(tensor, resumed["env"]["sim"][name]), name
    with open(tmp_path / "resumed" / "metrics.csv") as handle:
        assert [int(r["update"]) for r in csv.DictReader(handle)] == [1, 2, 3, 4, 5, 6]


def test_resuming_with_a_changed_config_names_the_key(tmp_path):
    train(tiny_config(total_env_steps=32), WORLD, tmp_path, env_factory=tiny_env)
    with pytest.raises(ValueError, match=r"train\.lr"):
        train(tiny_config(total_env_steps=64, lr=1e-3), WORLD, tmp_path, resume=True, env_factory=tiny_env)


def test_a_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    real_loss, calls = mappo.policy_loss, []
    per_update = 2 * 2  # epochs * minibatches

    def poisoned(*args):
        calls.append(1)
        loss, ratio = real_loss(*args)
        return (loss * math.nan if len(calls) > 2 * per_update else loss), ratio

    monkeypatch.setattr(mappo, "policy_loss", poisoned)
    with pytest.raises(TrainingDiverged, match=r"update 3 .*policy_loss=nan.*checkpoint.*update 2"):
        train(tiny_config(), WORLD, tmp_path, env_factory=tiny_env)
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert checkpoint["update"] == 2
    assert all(bool(torch.isfinite(w).all()) for w in checkpoint["model"].values())


def test_an_infinite_learning_rate_is_caught_before_any_checkpoint(tmp_path):
    with pytest.raises(TrainingDiverged, match="no checkpoint was written yet"):
        train(tiny_config(lr=math.inf), WORLD, tmp_path, env_factory=tiny_env)
    assert not (tmp_path / "checkpoint.pt").exists()


def test_the_curriculum_grows_by_ten_after_m_episodes_without_a_new_best_and_stops_at_260():
    curriculum = Curriculum(start=10, increment=10, maximum=260, patience=3)
    assert curriculum.limit == 10
    curriculum.observe(5.0)                      # a new best
    assert [curriculum.observe(1.0) for _ in range(3)] == [False, False, True]
    assert curriculum.limit == 20
    curriculum.observe(1.0)
    curriculum.observe(6.0)                      # a new best restarts the count
    curriculum.observe(1.0)
    curriculum.observe(1.0)
    assert curriculum.limit == 20
    for _ in range(3 * 40):
        curriculum.observe(0.0)
    assert curriculum.limit == 260 and curriculum.finished


def test_a_curriculum_that_resets_its_best_waits_for_a_plateau_at_each_limit():
    curriculum = Curriculum(start=10, increment=10, maximum=260, patience=2, reset_best=True)
    for episode_return in (5.0, 1.0, 1.0):
        curriculum.observe(episode_return)
    assert curriculum.limit == 20
    curriculum.observe(-3.0)                     # the first episode at 20 is the new best
    curriculum.observe(-4.0)
    assert curriculum.limit == 20
    curriculum.observe(-4.0)
    assert curriculum.limit == 30


def test_gae_with_lambda_one_is_the_papers_truncated_return_estimator():
    gamma, T = 0.9, 4
    rewards = torch.tensor([1.0, -2.0, 0.5, 3.0])
    values = torch.tensor([0.3, 0.1, -0.4, 0.8])
    next_value = torch.tensor(2.0)
    advantages = compute_gae(rewards, values, torch.zeros(T), next_value, gamma, 1.0)
    for t in range(T):
        # eq. 14: -V(s_t) + r_t + gamma r_{t+1} + ... + gamma^{T-t} V(s_T)
        expected = -values[t] + sum(gamma ** (k - t) * rewards[k] for k in range(t, T)) + gamma ** (T - t) * next_value
        assert advantages[t].item() == pytest.approx(expected.item(), rel=1e-6)


def test_gae_does_not_bootstrap_across_an_episode_end():
    rewards, values = torch.tensor([1.0, 1.0]), torch.tensor([0.0, 5.0])
    advantages = compute_gae(rewards, values, torch.tensor([1.0, 0.0]), torch.tensor(7.0), 0.5, 0.95)
    assert advantages[0].item() == pytest.approx(1.0)            # r_0 - V(s_0), nothing after the end
    assert advantages[1].item() == pytest.approx(1.0 + 0.5 * 7.0 - 5.0)


def _observation(batch=3, agents=2, size=12, pheromone=True, seed=0):
    generator = torch.Generator().manual_seed(seed)
    observation = {
        "grid": torch.randint(0, 256, (batch, agents, 3, size, size), dtype=torch.uint8, generator=generator),
        "state": torch.randint(0, 256, (batch, 4, size, size), dtype=torch.uint8, generator=generator),
    }
    if pheromone:
        observation["pheromone"] = 10 * torch.rand(batch, agents, 11, 11, generator=generator)
    return observation


def test_the_ippo_critic_ignores_the_global_state():
    observation = _observation()
    model = ActorCritic.for_observation(observation, 10.0, paper_network("local", patch=2))
    other_state = torch.randint(0, 256, observation["state"].shape, dtype=torch.uint8)
    with torch.no_grad():
        value = model.value(observation["grid"], observation["pheromone"], observation["state"])
        assert torch.equal(value, model.value(observation["grid"], observation["pheromone"], other_state))
        assert torch.equal(value, model.value(observation["grid"], observation["pheromone"], None))


def test_the_centralised_critic_reads_the_global_state_and_tells_agents_apart():
    observation = _observation()
    model = ActorCritic.for_observation(observation, 10.0, paper_network(patch=2))
    other_state = torch.randint(0, 256, observation["state"].shape, dtype=torch.uint8)
    with torch.no_grad():
        value = model.value(observation["grid"], observation["pheromone"], observation["state"])
        assert not torch.equal(value, model.value(observation["grid"], observation["pheromone"], other_state))
    assert value.shape == (3, 2) and not torch.equal(value[:, 0], value[:, 1])


def test_the_network_works_without_a_pheromone_observation_and_leaves_inputs_untouched():
    observation = _observation(pheromone=False, size=60)
    model = ActorCritic.for_observation(observation, 10.0, paper_network())
    assert model.actor.encoder.pheromone is None
    before = {key: value.clone() for key, value in observation.items()}
    with torch.no_grad():
        assert model.logits(observation["grid"], None).shape == (3, 2, 4)
        assert model.value(observation["grid"], None, observation["state"]).shape == (3, 2)
    for key, value in observation.items():
        assert torch.equal(value, before[key])


def test_config_overrides_are_checked():
    from piloc.cli.train import load_run_config

    train_cfg, world_cfg = load_run_config(["train.num_envs=8", "world.n_agents=3", "train.network.egocentric.hidden=16"])
    assert (train_cfg.num_envs, world_cfg.n_agents, train_cfg.network.egocentric.hidden) == (8, 3, 16)
    with pytest.raises(ValueError, match="num_envs"):
        load_run_config(["train.num_env=8"])
    with pytest.raises(ValueError, match="critic_input"):
        load_run_config(["train.network.critic_input=everything"])


def test_the_masked_egocentric_policy_beats_a_uniform_random_policy_on_a_small_map(tmp_path):
    config = TrainConfig(total_env_steps=16 * 32 * 25, num_envs=16, rollout_length=32, lr=1e-3, critic_lr=1e-3,
                         epochs=2, minibatches=8, curriculum=False, checkpoint_every=1000, progress=False,
                         torch_threads=1, validate_every=0, network=TINY_NET)
    train(config, WORLD, tmp_path, env_factory=tiny_env)
    policy = load_policy(tmp_path / "policy.pt")

    def trained(observation, generator):
        return policy.act(observation, deterministic=False)

    def uniform(observation, generator):
        return torch.randint(0, 4, observation["grid"].shape[:2], generator=generator)

    random_return, random_found = mean_return(uniform)
    trained_return, trained_found = mean_return(trained)
    # Random walks on this map: about -44 and 1.6 targets of 2.
    assert trained_return > random_return + 15, (trained_return, random_return)
    assert trained_found >= random_found, (trained_found, random_found)


def test_the_value_normaliser_round_trips_and_tracks_the_mean():
    norm = mappo.ValueNorm(beta=0.9)
    returns = 5.0 + 2.0 * torch.randn(1000, generator=torch.Generator().manual_seed(0))
    norm.update(returns)
    mean, std = norm.mean_std()
    assert mean == pytest.approx(returns.mean().item(), rel=1e-6) and std == pytest.approx(2.0, rel=0.1)
    assert torch.allclose(norm.denormalize(norm.normalize(returns)), returns, atol=1e-5)
    assert mappo.ValueNorm(beta=0.9, enabled=False).normalize(returns) is not None
    assert mappo.ValueNorm(beta=0.9, enabled=False).mean_std() == (0.0, 1.0)


def test_the_train_command_parses_overrides_and_runs(tmp_path, monkeypatch):
    from piloc.cli import main

    seen = {}

    def fake_train(train_cfg, world_cfg, run_dir, resume=False, env_factory=None, experiment=None,
                   validation_env_factory=None):
        seen.update(train=train_cfg, world=world_cfg, run_dir=run_dir, resume=resume,
                    env=env_factory(world_cfg, train_cfg.num_envs), experiment=experiment,
                    validation_env=validation_env_factory(world_cfg, 4))
        return {}

    monkeypatch.setattr(mappo, "train", fake_train)
    # The experiment name may stand before or after the options and overrides.
    assert main(["train", "piloc-com", "--run-dir", str(tmp_path), "train.num_envs=8", "world.n_targets=3"]) == 0
    assert seen["train"].num_envs == 8 and seen["world"].n_targets == 3 and not seen["resume"]
    assert seen["experiment"].comm.name == "none"  # piloc-com: trained without communication
    assert seen["env"].batch_size == 8 and seen["env"].config.n_targets == 3
    # Validation plays the experiment's own env on the train split, each episode frozen at its end.
    validation = seen["validation_env"]
    assert not validation.autoreset and validation.comm.__class__ is seen["env"].comm.__class__
    assert validation.sim.n_maps == seen["env"].sim.n_maps


def test_resuming_refuses_another_comm_strategy_or_map_set_and_keeps_the_run(tmp_path, capsys):
    from piloc.cli import main

    run = tmp_path / "run"
    start = ["train", "piloc", "--run-dir", str(run), "train=tiny", "train.total_env_steps=32", "train.num_envs=4",
             "train.rollout_length=8", "train.validate_every=0", "maps.source=rooms", "maps.count=4"]
    assert main(start) == 0
    recorded, checkpoint = (run / "config.yaml").read_text(), (run / "checkpoint.pt").read_bytes()
    for change, named in (("comm=global", "comm.name: 'range' -> 'global'"),
                          ("maps.count=5", "maps.count: 4 -> 5"),
                          ("rewards.exploration.weight=2", "rewards.exploration.weight: 1.0 -> 2.0")):
        assert main(["train", "--run-dir", str(run), "--resume", change]) == 2
        assert named in capsys.readouterr().err
        # Refused before anything is written: the run stays as it was.
        assert (run / "config.yaml").read_text() == recorded and (run / "checkpoint.pt").read_bytes() == checkpoint
    # Extending the budget is what a resume is for.
    assert main(["train", "--run-dir", str(run), "--resume", "train.total_env_steps=64"]) == 0
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert int(rows[-1]["env_steps"]) == 64


def test_the_train_command_rejects_two_experiment_names(tmp_path):
    from piloc.cli import main

    assert main(["train", "piloc", "piloc-ph", "--run-dir", str(tmp_path)]) == 2


def test_the_benchmark_table_marks_each_target():
    from piloc.train.bench import markdown_table

    result = {"machine": "cpu", "config": "default", "agent_steps_per_s": 1500.0, "share_simulator": 0.2,
              "share_rollout_forward": 0.2, "share_update": 0.55, "share_other": 0.05,
              "forward_mflop_per_sample": 3.0, "train_mflop_per_sample": 9.0, "update_gflops": 40.0,
              "rollout_forward_gflops": 20.0, "matmul_gflops": 100.0, "update_vs_matmul": 0.4}
    table = markdown_table(result)
    assert "| end-to-end training | 1,500 agent-steps/s | >= 2,500 | MISSED |" in table
    assert "| simulator share | 20.0% | <= 10% | MISSED |" in table
    assert "| update / float32 matmul | 40% | >= 35% | met |" in table


def test_the_benchmark_reports_the_median_run_and_lists_them_all():
    from piloc.train.bench import markdown_table, median_run

    base = {"machine": "cpu", "config": "default", "share_simulator": 0.02, "share_rollout_forward": 0.2,
            "share_update": 0.75, "share_other": 0.03, "forward_mflop_per_sample": 10.0,
            "train_mflop_per_sample": 30.0, "update_gflops": 90.0, "rollout_forward_gflops": 40.0,
            "matmul_gflops": 250.0}
    runs = [dict(base, update_vs_matmul=r, agent_steps_per_s=s) for r, s in ((0.40, 1100.0), (0.33, 1300.0),
                                                                             (0.37, 1200.0))]
    row = median_run(runs)
    assert (row["update_vs_matmul"], row["agent_steps_per_s"]) == (0.37, 1200.0)
    assert row["runs_update_vs_matmul"] == [0.40, 0.33, 0.37]
    table = markdown_table(row)
    assert "all runs: 40%, 33%, 37%; agent-steps/s: 1,100, 1,300, 1,200" in table
    assert "| update / float32 matmul | 37% | >= 35% | met |" in table


def test_the_bench_command_forwards_its_options_in_the_order_typed(monkeypatch):
    from piloc.cli import main
    from piloc.train import bench

    seen = []
    monkeypatch.setattr(bench, "main", lambda argv: seen.append(list(argv)) or 0)
    assert main(["bench", "train", "--repeats", "2", "train.seed=3", "--updates", "5"]) == 0
    assert seen == [["--repeats", "2", "train.seed=3", "--updates", "5"]]


def test_training_runs_without_the_pheromone_observation(tmp_path):
    import dataclasses

    world = dataclasses.replace(WORLD, pheromone_observation=False)
    train(tiny_config(total_env_steps=32), world, tmp_path, env_factory=tiny_env)
    model = load_model(tmp_path / "checkpoint.pt")
    assert model.window is None and model.actor.local.convs[0].in_channels == 4


def test_the_training_curve_is_drawn_from_metrics_csv(tmp_path):
    from piloc.cli import main

    columns = ["agent_steps", "wall_time", "episode_return", "success_rate", "curriculum_limit"]
    rows = [[1000 * i, 10.0 * i, -float(i), i / 10, 10 + 10 * (i // 3)] for i in range(1, 8)]
    (tmp_path / "metrics.csv").write_text(
        ",".join(columns) + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n"
    )
    out = tmp_path / "curve.png"
    assert main(["train-curve", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_env_state_round_trips_and_a_checkpoint_missing_a_tensor_is_refused():
    env = make_env(load_config("piloc"), 2, world=WORLD, maps=MAPS)
    env.reset(seed=3)
    for _ in range(5):
        env.step(torch.zeros(2, WORLD.n_agents, dtype=torch.int32))
    saved = mappo.env_state_dict(env)
    assert "pheromone_cells" in saved["sim"] and "last_seen" in saved["sim"]
    other = make_env(load_config("piloc"), 2, world=WORLD, maps=MAPS)
    other.reset(seed=9)
    mappo.load_env_state_dict(other, saved)
    for name, value in saved["sim"].items():
        got = other.sim.reward_coefficients if name == "reward_coefficients" else getattr(other.sim, name)
        assert torch.equal(got, value), name
    # A checkpoint from before a state tensor existed cannot resume exactly: say so.
    del saved["sim"]["pheromone_cells"]
    with pytest.raises(ValueError, match=r"simulator state has no 'pheromone_cells'.*older piloc"):
        mappo.load_env_state_dict(other, saved)


@pytest.mark.parametrize("planner, overrides", [("hybrid", []), ("late-frontier", ["fallback.params.after=6"])])
def test_a_planners_state_round_trips_with_the_env(planner, overrides):
    config = load_config("piloc", [f"fallback={planner}", *overrides])
    env = make_env(config, 2, world=WORLD, maps=MAPS)
    env.reset(seed=3)
    for t in range(12):
        env.step(torch.full((2, WORLD.n_agents), t % 2 * 2, dtype=torch.int32))  # pace: the planner takes over
    saved = env.state_dict()
    assert set(saved["planner"]) == {"plans", "workspace"}
    other = make_env(config, 2, world=WORLD, maps=MAPS)
    other.reset(seed=9)
    other.load_state_dict(saved)
    actions = torch.zeros((2, WORLD.n_agents), dtype=torch.int32)
    driven = 0
    for _ in range(8):
        first, second = env.step(actions), other.step(actions)
        assert torch.equal(first[1], second[1]) and torch.equal(first[4]["fallback"], second[4]["fallback"])
        driven += int(second[4]["fallback"].sum())
    assert driven > 0, "the planner drove agents after the state was loaded"


def test_simulator_state_cannot_be_rebound():
    env = make_env(load_config("piloc"), 1, world=WORLD, maps=MAPS)
    with pytest.raises(AttributeError, match="bound to the step kernels by address"):
        env.sim.known = torch.zeros_like(env.sim.known)


def validating_env(world, batch_size):
    return make_env(load_config("piloc"), batch_size, world=world, maps=MAPS, autoreset=False)


def test_validation_changes_nothing_in_training_and_keeps_the_best_policy(tmp_path):
    plain = tiny_config(total_env_steps=4 * 8 * 4)
    validated = tiny_config(total_env_steps=4 * 8 * 4, validate_every=2, validation_scenarios=6)
    train(plain, WORLD, tmp_path / "plain", env_factory=tiny_env)
    train(validated, WORLD, tmp_path / "validated", env_factory=tiny_env, validation_env_factory=validating_env)
    a = torch.load(tmp_path / "plain" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "validated" / "checkpoint.pt", weights_only=False)
    assert all(torch.equal(a[name], b["model"][name]) for name in a), "validation left training untouched"
    with open(tmp_path / "validated" / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    validated_rows = [row for row in rows if row["val_success_rate"]]
    assert [int(row["update"]) for row in validated_rows] == [2, 4]
    best = max(validated_rows, key=lambda row: (float(row["val_success_rate"]), -float(row["val_average_steps"])))
    saved_best = torch.load(tmp_path / "validated" / "policy-best.pt", weights_only=False)
    assert saved_best["network"]["validation"]["success_rate"] == pytest.approx(float(best["val_success_rate"]))
    assert b["best_validation"]["success_rate"] == pytest.approx(float(best["val_success_rate"]))
    assert load_policy(tmp_path / "validated" / "policy-best.pt").act(
        tiny_env(WORLD, 2).reset(seed=1), deterministic=True).shape == (2, 2)


def test_the_rollout_values_are_each_steps_critic_value_in_step_and_env_order():
    """mappo.rollout_values runs the critic on several stored steps at once; each step must get its own values."""
    from piloc.train.egocentric import critic_scalars
    from piloc.train.models import build_model

    envs, steps = 3, 5
    env = tiny_env(WORLD, envs)
    observation = env.reset(seed=4)
    model = build_model(TINY_NET, observation, WORLD.pheromone_max).eval()
    generator = torch.Generator().manual_seed(0)
    per_step, stored = [], []
    with torch.no_grad():
        for _ in range(steps):
            inputs = model.prepare(observation["grid"], observation.get("pheromone"), observation.get("state"),
                                   critic_scalars(env.sim.targets_found, env.sim.step_count, WORLD.n_targets,
                                                  WORLD.max_steps))
            stored.append(inputs)
            per_step.append(model.value_of(inputs))
            observation = env.step(torch.randint(0, 4, (envs, WORLD.n_agents), generator=generator))[0]
        storage = {key: torch.stack([inputs[key] for inputs in stored]) for key in stored[0]}
        # Two steps a pass (6 samples with 3 envs): the passes split the 5 steps 2 + 2 + 1.
        values = mappo.rollout_values(model, storage, batch=2 * envs)
    assert values.shape == (steps, envs, WORLD.n_agents)
    assert not torch.equal(per_step[0], per_step[-1]), "the steps differ, so a mixed-up order would show"
    for t in range(steps):
        torch.testing.assert_close(values[t], per_step[t], rtol=1e-5, atol=1e-6)


def test_the_same_validation_twice_gives_the_same_result():
    from piloc.train.models import build_model
    from piloc.train.validation import ModelPolicy, Validator

    env = validating_env(WORLD, 5)
    model = build_model(TINY_NET, env.reset(seed=0), WORLD.pheromone_max)
    validator = Validator(env, 5, 3, WORLD.max_steps)
    policy = ModelPolicy(model, 7, mappo.autocast_for("float32"))
    first, second = validator.run(policy), validator.run(policy)
    assert (first.success_rate, first.average_steps) == (second.success_rate, second.average_steps)


def test_a_time_limit_stops_the_run_after_the_update_that_crosses_it(tmp_path):
    config = tiny_config(total_env_steps=4 * 8 * 50, time_limit_minutes=1e-6, validate_every=10,
                         validation_scenarios=4)
    row = train(config, WORLD, tmp_path, env_factory=tiny_env, validation_env_factory=validating_env)
    assert row["update"] == 1, "stopped after the first update"
    assert row["val_success_rate"] == row["val_success_rate"], "validated at the end"
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert checkpoint["update"] == 1 and checkpoint["wall_time"] > 0


def test_wall_time_counts_on_across_a_resume(tmp_path):
    train(tiny_config(total_env_steps=4 * 8 * 2), WORLD, tmp_path, env_factory=tiny_env)
    before = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["wall_time"]
    row = train(tiny_config(total_env_steps=4 * 8 * 3), WORLD, tmp_path, resume=True, env_factory=tiny_env)
    assert row["update"] == 3 and row["wall_time"] > before


@pytest.mark.parametrize("precision", ["bfloat16", "float32"])
def test_each_precision_trains_and_is_recorded_in_the_policy(tmp_path, precision):
    train(tiny_config(total_env_steps=4 * 8 * 2, precision=precision), WORLD, tmp_path, env_factory=tiny_env)
    saved = torch.load(tmp_path / "policy.pt", weights_only=False)
    assert saved["network"]["precision"] == precision


def test_auto_precision_is_bfloat16_exactly_where_the_cpu_has_amx(monkeypatch):
    monkeypatch.setattr(mappo, "cpu_has_amx", lambda: True)
    assert mappo.resolve_precision("auto") == "bfloat16"
    monkeypatch.setattr(mappo, "cpu_has_amx", lambda: False)
    assert mappo.resolve_precision("auto") == "float32"
    assert mappo.resolve_precision("bfloat16") == "bfloat16"


def test_the_paper_model_trains_too(tmp_path):
    train(tiny_config(total_env_steps=4 * 8 * 2, network=TINY_PAPER_NET), WORLD, tmp_path, env_factory=tiny_env)
    model = load_model(tmp_path / "policy.pt")
    assert model.cfg.model == "paper" and not model.cfg.action_mask


def test_a_run_folder_from_before_train_device_still_resumes(tmp_path):
    """config.yaml files written before train.device existed lack the key; resuming them must work."""
    train(tiny_config(total_env_steps=4 * 8 * 2), WORLD, tmp_path, env_factory=tiny_env)
    config = tmp_path / "config.yaml"
    text = config.read_text()
    assert text.count("  device: cpu\n") == 1
    config.write_text(text.replace("  device: cpu\n", ""))
    row = train(tiny_config(total_env_steps=4 * 8 * 3), WORLD, tmp_path, resume=True, env_factory=tiny_env)
    assert row["update"] == 3


def test_the_training_benchmark_measures_the_default_experiments_model():
    from piloc.config import load_config, train_config
    from piloc.train.bench import run_config

    train_cfg, world_cfg = run_config()
    assert train_cfg.network == train_config(load_config("piloc")).network
    assert train_cfg.network.egocentric.frontier_channel and train_cfg.network.egocentric.plan_hint
    assert world_cfg.pheromone_observation, "the piloc experiment's world"
    plain, _ = run_config(["model=egocentric", "train.epochs=2"])
    assert not plain.network.egocentric.plan_hint and plain.epochs == 2


def test_ship_select_plays_both_candidates_on_fresh_scenarios_and_ships_the_better(tmp_path):
    from piloc.eval.policies import CheckpointPolicy
    from piloc.train.ship import select_policy, ship_policy
    from piloc.train.validation import Validator

    run = tmp_path / "run"
    validated = tiny_config(total_env_steps=4 * 8 * 4, validate_every=2, validation_scenarios=6)
    train(validated, WORLD, run, env_factory=tiny_env, validation_env_factory=validating_env)
    chosen, results = select_policy(run, 6, seed=5, env=validating_env(WORLD, 6))
    assert [path.name for path, _ in results] == ["policy-best.pt", "policy.pt"]
    for path, result in results:  # each candidate played on the seed-5 scenarios, as a validation would
        again = Validator(validating_env(WORLD, 6), 6, 5, WORLD.max_steps).run(CheckpointPolicy(str(path)))
        assert (result.success_rate, result.average_steps) == (again.success_rate, again.average_steps)
    (best_file, best), (last_file, last) = results
    expected = last_file if (last.success_rate, -last.average_steps) > (best.success_rate, -best.average_steps) \
        else best_file
    assert chosen == expected
    ship_policy(run, "tiny", tmp_path / "out", source=chosen)
    observation = tiny_env(WORLD, 3).reset(seed=2)
    assert torch.equal(load_policy(tmp_path / "out" / "tiny.pt").act(observation, deterministic=True),
                       load_policy(chosen).act(observation, deterministic=True))
    with pytest.raises(ValueError, match="validation_seed"):
        select_policy(run, 6, seed=validated.validation_seed, env=validating_env(WORLD, 6))
