"""train.init_from and train.trainable=late-head (piloc.train.warm_start): a second stage on a trained file."""

from dataclasses import replace

import pytest
import torch
from small_world import TINY_NET, WORLD, straight_and_resumed, tiny_env
from test_goal_hint import SHOWN_FROM, fresh_env
from test_imitation import LATE_HEAD, head_net, shown_inputs
from test_train import tiny_config

from piloc.config import ConfigError, load_config, train_config
from piloc.train.checkpoints import load_verified, save_verified
from piloc.train.mappo import train
from piloc.train.policy import export_policy, load_model, policy_file
from piloc.train.warm_start import init_from_file

#: The default model's kind of actor, small: the own-map hint as a learned logit bias, no flag, no late head.
OWN_HINT_NET = replace(TINY_NET, egocentric=replace(TINY_NET.egocentric, plan_hint=True, plan_hint_bias=2.0))


@pytest.fixture(scope="module")
def first_stage(tmp_path_factory):
    """A short run of the own-hint actor: its policy.pt (actor and critic) and an actor-only copy."""
    run = tmp_path_factory.mktemp("first") / "run"
    train(tiny_config(network=OWN_HINT_NET, total_env_steps=4 * 8 * 3), WORLD, run, env_factory=tiny_env)
    return run / "policy.pt", export_policy(run / "policy.pt", run.parent / "actor-only.pt")


def test_a_late_head_network_started_from_a_file_first_plays_exactly_as_the_file_does(first_stage):
    full, _ = first_stage
    source = load_model(full)
    target, inputs, shown = shown_inputs(head_net())
    report = init_from_file(target, full)
    assert set(report["started"]) == LATE_HEAD
    assert report["widened"] == ["actor.hidden.weight"] and not report["fresh"]
    # The file's network, shown the same hint (the planner's move where it is shown, the
    # own-map hint elsewhere), plays the same logits: the late head starts as the early one,
    # and the hidden layer's hint_shown column starts at zero (the wider product only
    # rounds differently, in the last float32 digits).
    source_inputs = {key: value for key, value in inputs.items() if key != "hint_shown"}
    with torch.no_grad():
        torch.testing.assert_close(target.logits_of(inputs), source.logits_of(source_inputs),
                                   rtol=1e-6, atol=1e-6)
        assert bool((target.actor.hidden.weight[:, -1] == 0).all())
        assert bool(shown.any()), "some agents see the planner's move, so the late head is compared too"


def test_an_actor_only_file_leaves_the_critic_as_initialised(first_stage):
    _, actor_only = first_stage
    target, *_ = shown_inputs(head_net())
    before = {name: value.clone() for name, value in target.state_dict().items()}
    report = init_from_file(target, actor_only)
    assert report["fresh"] and all(name.startswith("critic.") for name in report["fresh"])
    for name in report["fresh"]:
        assert torch.equal(target.state_dict()[name], before[name]), name
    saved = load_verified(actor_only)["model"]
    for name in report["copied"]:
        assert torch.equal(target.state_dict()[name], saved[name]), name


def test_a_file_of_another_shape_or_no_file_is_refused_with_the_weight_named(first_stage, tmp_path):
    full, _ = first_stage
    wider = replace(head_net(), egocentric=replace(head_net().egocentric, features=48))
    target, *_ = shown_inputs(wider)
    with pytest.raises(ValueError, match=r"actor\.local\.fc\.weight is \(32, .*\) in the file and \(48, .*\)"):
        init_from_file(target, full)
    with pytest.raises(FileNotFoundError, match="train.init_from=.*no such file"):
        init_from_file(target, tmp_path / "missing.pt")
    # A file with a late head cannot start a network without one: its late head would have nowhere to go.
    head_file = tmp_path / "head.pt"
    late, *_ = shown_inputs(head_net())
    save_verified(policy_file(late, {"config": "a late-head network"}), head_file, "policy")
    plain, *_ = shown_inputs(replace(head_net(), egocentric=replace(head_net().egocentric, plan_hint_late_head=False)))
    with pytest.raises(ValueError, match="has no place for the file's actor.out_late"):
        init_from_file(plain, head_file)


def second_stage_config(start, **changes):
    return tiny_config(network=head_net(), init_from=str(start), trainable="late-head", imitation_weight=1.0,
                       imitation_after=SHOWN_FROM, imitation_replaces_ppo=True, curriculum=False,
                       total_env_steps=4 * 8 * 4, **changes)


def test_training_only_the_late_head_keeps_every_other_weight_of_the_file(first_stage, tmp_path):
    full, _ = first_stage
    train(second_stage_config(full), WORLD, tmp_path / "late", env_factory=fresh_env)
    trained = torch.load(tmp_path / "late" / "checkpoint.pt", weights_only=False)["model"]
    started, *_ = shown_inputs(head_net())
    init_from_file(started, full)
    start = started.state_dict()
    moved = {name for name, weights in trained.items() if not torch.equal(weights, start[name])}
    assert moved == LATE_HEAD, "the imitation term moves the late head, and nothing else moves"


def test_a_second_stage_resumes_bit_identically(first_stage, tmp_path):
    full, _ = first_stage
    straight, resumed = straight_and_resumed(second_stage_config(full), tmp_path, fresh_env)
    for name, weights in straight["model"].items():
        assert torch.equal(weights, resumed["model"][name]), name


def test_late_head_training_needs_a_late_head_and_mappo():
    with pytest.raises(ConfigError, match="trainable=late-head trains only the late head, but the network has none"):
        train_config(load_config("piloc", ["train.trainable=late-head"]))
    with pytest.raises(ConfigError, match="train.trainable"):
        train_config(load_config("piloc", ["train.trainable=trunk"]))
    with pytest.raises(ConfigError, match="train.init_from and train.trainable are for algo=mappo"):
        train_config(load_config("piloc", ["algo=qmix", "train.init_from=piloc/policies/piloc.pt"]))
    with pytest.raises(ConfigError, match="needs train.init_from=FILE to freeze a trained play"):
        train_config(load_config("piloc", ["model=egocentric-lean-frontier-head", "train=late-head"]))
    stage = train_config(load_config("piloc", ["model=egocentric-lean-frontier-head", "train=late-head",
                                               "train.init_from=piloc/policies/piloc.pt"]))
    assert stage.trainable == "late-head" and stage.init_from == "piloc/policies/piloc.pt"
    assert stage.imitation_weight == 1.0 and stage.imitation_replaces_ppo and not stage.curriculum
    assert stage.time_limit_minutes == 4.0, "the preset's stage fits a 56-minute first stage into the hour"
