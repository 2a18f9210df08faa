"""The off-policy baselines: QMIX's mixer and targets, MASAC's critics, masking, resume and learning."""

import csv

import pytest
import torch
from small_world import TINY_NET, WORLD, Killed, mean_return, tiny_env

from piloc.train.config import ConfigError, OffPolicyConfig, QmixConfig, TrainConfig
from piloc.train.mappo import TrainingDiverged, train
from piloc.train.masac import MasacLearner
from piloc.train.models import build_model
from piloc.train.offpolicy import METRIC_FIELDS
from piloc.train.policy import load_policy
from piloc.train.qmix import QmixLearner, mixer_state, update_targets
from piloc.train.replay import Batch

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def offpolicy_config(algo: str, **changes) -> TrainConfig:
    values = dict(algo=algo, total_env_steps=4 * 8 * 6, num_envs=4, rollout_length=8, checkpoint_every=1,
                  progress=False, torch_threads=1, network=TINY_NET, validate_every=0, curriculum_start=4,
                  curriculum_increment=4, curriculum_max=12, curriculum_patience=3,
                  offpolicy=OffPolicyConfig(replay_capacity=64, batch_size=16, gradient_steps=2, learning_starts=8))
    values.update(changes)
    return TrainConfig(**values).validate()


def observation(batch=5, seed=0):
    env = tiny_env(WORLD, batch)
    obs = env.reset(seed=seed)
    for _ in range(3):
        obs, *_ = env.step(torch.randint(0, 4, (batch, WORLD.n_agents), generator=torch.Generator().manual_seed(1)))
    return env, {key: value.clone() for key, value in obs.items()}


def qmix_learner(**changes):
    cfg = offpolicy_config("qmix", **changes)
    env, obs = observation()
    model = build_model(cfg.network, obs, WORLD.pheromone_max)
    return QmixLearner(model, cfg, WORLD.n_agents, WORLD.n_targets, WORLD.max_steps, WORLD.map_size), env, obs


def test_the_mixer_is_monotonic_in_every_agents_q():
    learner, _, _ = qmix_learner()
    torch.manual_seed(0)
    q = torch.randn(64, WORLD.n_agents, 1, requires_grad=True) * 10
    q.retain_grad()
    state = torch.randn(64, learner.state_dim)
    learner.mixer(q, state).sum().backward()
    assert bool((q.grad >= 0).all()), "dQ_tot/dQ_i must be >= 0 for every agent and state"
    assert float(q.grad.abs().sum()) > 0


def test_the_mixer_reads_a_compact_view_of_the_global_state():
    state = torch.zeros(2, 4, 12, 12, dtype=torch.uint8)
    state[0, 1, :4, :4] = 255
    view = mixer_state(state, torch.tensor([0, 1]), torch.tensor([0, 15]), 4, 2, 30)
    assert view.shape == (2, 4 * 3 * 3 + 2)
    assert view[0, 9].item() == 1.0 and view[0, :9].sum() == 0  # plane 1, block (0, 0)
    assert torch.allclose(view[1, -2:], torch.tensor([0.5, 0.5]))


def test_polyak_targets_move_by_tau_and_hard_targets_copy_every_n_steps():
    online, target = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = target.weight.detach().clone()
    update_targets([(online, target)], OffPolicyConfig(target_update="polyak", tau=0.25), 1)
    assert torch.allclose(target.weight, before + 0.25 * (online.weight - before))
    target = torch.nn.Linear(3, 2)
    hard = OffPolicyConfig(target_update="hard", target_update_every=3)
    update_targets([(online, target)], hard, 2)
    assert not torch.equal(target.weight, online.weight)
    update_targets([(online, target)], hard, 3)
    assert torch.equal(target.weight, online.weight)


@pytest.mark.parametrize("algo", ["qmix", "masac"])
def test_masked_moves_are_never_chosen_exploring_or_not(algo):
    cfg = offpolicy_config(algo, qmix=QmixConfig(epsilon_start=1.0, epsilon_end=1.0))
    _, obs = observation(batch=64)
    model = build_model(cfg.network, obs, WORLD.pheromone_max)
    learner_class = QmixLearner if algo == "qmix" else MasacLearner
    learner = learner_class(model, cfg, WORLD.n_agents, WORLD.n_targets, WORLD.max_steps, WORLD.map_size)
    inputs = model.prepare(obs["grid"], obs.get("pheromone"))
    assert not bool(inputs["mask"].all()), "the test needs some refused moves"
    generator = torch.Generator().manual_seed(0)
    for env_steps in (0, 10**9):  # all random (epsilon 1), then QMIX's greedy part too
        if algo == "qmix" and env_steps:
            learner.cfg.qmix.epsilon_end = 0.0
        for _ in range(20):
            moves = learner.act(inputs, generator, env_steps)
            assert bool(inputs["mask"].gather(-1, moves.unsqueeze(-1)).all()), "a refused move was chosen"


def test_a_refused_move_never_bootstraps_qmix():
    learner, _, obs = qmix_learner()
    inputs = learner.model.prepare(obs["grid"], obs.get("pheromone"))
    refused = ~inputs["mask"].reshape(-1, 4)
    assert bool(refused.any())

    def refused_moves_look_best(local, coarse):  # both networks value every refused move at 1e6
        return refused.float() * 1e6

    for model in (learner.model, learner.target_model):
        model.actor.forward = refused_moves_look_best
    k = obs["grid"].shape[0]
    zeros = torch.zeros(k, dtype=torch.int64)
    batch = Batch(observation=obs, actions=torch.zeros(k, WORLD.n_agents, dtype=torch.int64),
                  returns=torch.zeros(k, WORLD.n_agents), discount=torch.ones(k), next_observation=obs,
                  found=zeros, steps=zeros, next_found=zeros, next_steps=zeros)
    target = learner.targets(batch)
    assert bool((target.abs() < 1e3).all()), f"a refused move's value was bootstrapped: {target}"


@pytest.mark.parametrize("algo", ["qmix", "masac"])
def test_resuming_an_offpolicy_run_after_a_kill_gives_identical_weights_and_buffer(tmp_path, algo):
    config = offpolicy_config(algo)
    train(config, WORLD, tmp_path / "straight", env_factory=tiny_env)

    def kill_after_three(update, row):
        if update == 3:
            raise Killed

    with pytest.raises(Killed):
        train(config, WORLD, tmp_path / "resumed", env_factory=tiny_env, on_update=kill_after_three)
    saved = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)
    assert saved["update"] == 3 and saved["replay"]["rows_written"] == 3 * 8
    train(config, WORLD, tmp_path / "resumed", resume=True, env_factory=tiny_env)
    straight = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)
    resumed = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)
    assert straight["learner"]["gradient_steps"] > 0, "the test run must learn"
    for part, state in straight["learner"].items():
        if isinstance(state, dict) and all(isinstance(v, torch.Tensor) for v in state.values()):
            for name, tensor in state.items():
                assert torch.equal(tensor, resumed["learner"][part][name]), f"{part}.{name}"
    for name, tensor in straight["replay"]["observation"].items():
        assert torch.equal(tensor, resumed["replay"]["observation"][name]), name
    assert torch.equal(straight["replay"]["generator"], resumed["replay"]["generator"])
    with open(tmp_path / "resumed" / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert set(rows[0]) == set(METRIC_FIELDS) and float(rows[-1]["replay_gb"]) > 0


def test_a_nan_loss_stops_an_offpolicy_run(tmp_path, monkeypatch):
    monkeypatch.setattr(QmixLearner, "learn", lambda self, batch: {"loss": float("nan")})
    with pytest.raises(TrainingDiverged, match="loss=nan"):
        train(offpolicy_config("qmix"), WORLD, tmp_path, env_factory=tiny_env)


def test_offpolicy_settings_are_checked():
    with pytest.raises(ConfigError, match="learning_starts"):
        offpolicy_config("qmix", offpolicy=OffPolicyConfig(replay_capacity=8, learning_starts=16))
    with pytest.raises(ConfigError, match="algo"):
        offpolicy_config("dqn")
    with pytest.raises(ConfigError, match="float32"):
        offpolicy_config("masac", precision="bfloat16")


def _learns(algo: str, tmp_path, deterministic: bool, **changes):
    config = offpolicy_config(algo, total_env_steps=16 * 32 * 20, num_envs=16, rollout_length=32, lr=1e-3,
                              critic_lr=1e-3, curriculum=False, checkpoint_every=1000,
                              offpolicy=OffPolicyConfig(replay_capacity=320, batch_size=128, gradient_steps=8,
                                                        learning_starts=32, tau=0.02), **changes)
    train(config, WORLD, tmp_path, env_factory=tiny_env)
    policy = load_policy(tmp_path / "policy.pt")

    def trained(observation, generator):
        return policy.act(observation, deterministic=deterministic)

    def uniform(observation, generator):
        return torch.randint(0, 4, observation["grid"].shape[:2], generator=generator)

    return mean_return(uniform), mean_return(trained)


def test_qmix_beats_a_uniform_random_policy_on_a_small_map(tmp_path):
    (random_return, random_found), (trained_return, trained_found) = _learns(
        "qmix", tmp_path, True, qmix=QmixConfig(epsilon_env_steps=5000))
    assert trained_return > random_return + 15, (trained_return, random_return)
    assert trained_found >= random_found, (trained_found, random_found)


def test_masac_beats_a_uniform_random_policy_on_a_small_map(tmp_path):
    (random_return, random_found), (trained_return, trained_found) = _learns("masac", tmp_path, False)
    assert trained_return > random_return + 15, (trained_return, random_return)
    assert trained_found >= random_found, (trained_found, random_found)


def test_a_qmix_policy_file_acts_greedily_even_when_asked_to_sample(tmp_path):
    train(offpolicy_config("qmix", total_env_steps=4 * 8 * 2), WORLD, tmp_path, env_factory=tiny_env)
    policy = load_policy(tmp_path / "policy.pt")
    assert policy.greedy_only
    _, obs = observation(batch=16)
    greedy = policy.act(obs, deterministic=True)
    for _ in range(5):
        assert torch.equal(policy.act(obs, deterministic=False), greedy)


def test_the_trainer_table_reports_speed_samples_and_replay_memory():
    from piloc.train import bench

    rows = [{"algo": "mappo", "agent_steps_per_s": 1234.0, "share_update": 0.7, "samples_per_s": 5000.0,
             "replay_bytes_per_agent_step": float("nan"), "replay_gb": float("nan"),
             "replay_gb_per_million": float("nan")},
            {"algo": "qmix", "agent_steps_per_s": 900.0, "share_update": 0.8, "samples_per_s": 3000.0,
             "replay_bytes_per_agent_step": 18_500.0, "replay_gb": 2.42, "replay_gb_per_million": 18.5}]
    table = bench.algorithms_table(rows, TrainConfig())
    assert "| qmix | 900 | 80% | 3,000 | 18.5 kB | 2.42 GB | 18.50 GB |" in table
    assert "| mappo | 1,234 | 70% | 5,000 | — | — | — |" in table
    with pytest.raises(SystemExit):
        bench.main(["--algos", "mappo,dqn"])


def test_an_offpolicy_run_refuses_a_fallback_planner(tmp_path):
    from small_world import MAPS

    from piloc.config import load_config
    from piloc.env.build import make_env

    def with_planner(world, batch_size):
        return make_env(load_config("piloc", ["fallback=hybrid"]), batch_size, world=world, maps=MAPS)

    with pytest.raises(ValueError, match="fallback=none"):
        train(offpolicy_config("qmix"), WORLD, tmp_path, env_factory=with_planner)
