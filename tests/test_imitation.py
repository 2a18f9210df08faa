"""Imitation of late Frontier (``train.imitation_weight``, piloc.train.imitation): labels, loss, training."""

import csv
import math
from dataclasses import replace

import pytest
import torch
from small_world import MAPS, WORLD, straight_and_resumed
from test_train import tiny_config

from piloc.config import ConfigError, load_config, train_config
from piloc.env.action_mask import action_mask, agent_cells
from piloc.env.build import make_env
from piloc.train import features as feat
from piloc.train.features import MASKED_LOGIT
from piloc.train.imitation import NO_LABEL, imitation_loss, teacher_labels
from piloc.train.mappo import train
from piloc.train.policy import load_policy


def teacher_env(world, batch_size, autoreset=True):
    """The small world with the Frontier planner run beside the policy, as imitation needs."""
    config = load_config("piloc", ["train.imitation_weight=1"])
    return make_env(config, batch_size, world=world, maps=MAPS, autoreset=autoreset)


def test_labels_are_the_late_frontier_fallbacks_moves_step_for_step_across_auto_resets():
    # With after=0 both run the Frontier planner from every episode's start, so the
    # labels must be exactly the moves the late-frontier fallback makes, and -1 for
    # exactly the agents it hands back to the policy.
    # Short sight and long episodes: teams see the whole map while targets still
    # wander, and agents without a frontier left are handed back.
    world = replace(WORLD, max_steps=100, n_targets=4, view_radius=1.5)
    labelled_env = teacher_env(world, 4)
    fallback_env = make_env(load_config("piloc", ["fallback=late-frontier", "fallback.params.after=0"]), 4,
                            world=world, maps=MAPS)
    observation = labelled_env.reset(seed=5)
    fallback_env.reset(seed=5)
    policy_moves = torch.Generator().manual_seed(0)
    seen_labels = seen_handed_back = ended = 0
    for _ in range(3 * world.max_steps):
        labels = teacher_labels(labelled_env, after=0)
        assert labels.shape == (4, world.n_agents) and labels.dtype == torch.int64
        grid = observation["grid"]
        allowed = action_mask(grid[:, :, 0], *agent_cells(grid[:, :, 2]))          # [B, U, 4]
        labelled = labels >= 0
        assert bool(allowed.gather(-1, labels.clamp(min=0).unsqueeze(-1)).squeeze(-1)[labelled].all()), \
            "a label is never a move the agent's action mask refuses"
        proposed = torch.randint(0, 4, (4, world.n_agents), generator=policy_moves, dtype=torch.int32)
        executed = torch.where(labels >= 0, labels.to(torch.int32), proposed)
        observation, _, terminated, truncated, _ = labelled_env.step(executed)
        _, _, fallback_terminated, fallback_truncated, _ = fallback_env.step(proposed)
        taken_over = fallback_env.planner.active()
        assert torch.equal(taken_over, labels >= 0), "labelled exactly where the fallback takes over"
        assert torch.equal(labelled_env.sim.positions, fallback_env.sim.positions), "the same moves were made"
        assert torch.equal(terminated, fallback_terminated) and torch.equal(truncated, fallback_truncated)
        seen_labels += int(taken_over.sum())
        seen_handed_back += int((~taken_over).sum())
        ended += int((terminated | truncated).sum())
    assert seen_labels > 0 and seen_handed_back > 0 and ended >= 4


def test_no_sample_before_the_step_is_labelled_and_late_ones_are():
    env = teacher_env(WORLD, 4)
    env.reset(seed=3)
    early = late = 0
    for _ in range(WORLD.max_steps - 1):
        steps = env.sim.step_count.clone()
        labels = teacher_labels(env, after=10)
        assert bool((labels[steps < 10] == NO_LABEL).all()), "no label before step 10"
        early += int((steps < 10).sum())
        late += int((labels[steps >= 10] >= 0).sum())
        env.step(torch.randint(0, 4, (4, WORLD.n_agents), dtype=torch.int32))
    assert early > 0 and late > 0


def test_labels_need_an_env_that_plans_the_goal_hint():
    plain = make_env(load_config("piloc"), 2, world=WORLD, maps=MAPS)
    plain.reset(seed=0)
    with pytest.raises(ValueError, match="plans no goal hint"):
        teacher_labels(plain, after=0)


def test_the_loss_is_the_labelled_cross_entropy_over_all_samples():
    logits = torch.tensor([[[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, MASKED_LOGIT]],
                           [[0.0, 0.0, 3.0, 0.0], [1.0, 1.0, 1.0, 1.0]]])
    log_probs = torch.log_softmax(logits, dim=-1)
    # Sample (0, 1)'s label is a refused move: left out. Sample (1, 1) has none.
    labels = torch.tensor([[0, 3], [1, NO_LABEL]])
    loss, stats = imitation_loss(log_probs, labels)
    expected = -(log_probs[0, 0, 0] + log_probs[1, 0, 1]) / 4
    torch.testing.assert_close(loss, expected)
    assert stats["imitation_share"] == 0.5
    assert math.isclose(stats["imitation_loss"], float(-(log_probs[0, 0, 0] + log_probs[1, 0, 1]) / 2), rel_tol=1e-6)
    assert stats["imitation_agreement"] == 0.5, "sample (0, 0)'s likeliest move is its label, (1, 0)'s is not"
    none_loss, none_stats = imitation_loss(log_probs, torch.full((2, 2), NO_LABEL))
    assert float(none_loss) == 0.0 and none_stats["imitation_share"] == 0.0
    assert math.isnan(none_stats["imitation_loss"]) and math.isnan(none_stats["imitation_agreement"])


def agreement_with_the_teacher(policy_file, seed: int) -> float:
    """How often the policy's greedy move is the Frontier planner's, over every sample it labels (after=0)."""
    policy = load_policy(policy_file)
    env = teacher_env(WORLD, 8)
    observation = env.reset(seed=seed)
    agree = total = 0
    for _ in range(2 * WORLD.max_steps):
        labels = teacher_labels(env, after=0)
        actions = policy.act(observation, deterministic=True)
        labelled = labels >= 0
        agree += int((actions[labelled] == labels[labelled]).sum())
        total += int(labelled.sum())
        observation, *_ = env.step(actions)
    return agree / total


def test_imitation_moves_the_trained_policy_towards_the_frontier_planners_moves(tmp_path):
    settings = dict(total_env_steps=4 * 8 * 24, num_envs=4, rollout_length=8, curriculum=False, imitation_after=0)
    train(tiny_config(**settings), WORLD, tmp_path / "ppo", env_factory=teacher_env)
    train(tiny_config(**settings, imitation_weight=2.0), WORLD, tmp_path / "imitating", env_factory=teacher_env)
    plain = agreement_with_the_teacher(tmp_path / "ppo" / "policy.pt", seed=11)
    imitating = agreement_with_the_teacher(tmp_path / "imitating" / "policy.pt", seed=11)
    assert imitating > plain + 0.15, (plain, imitating)


def test_a_run_that_imitates_resumes_bit_identically(tmp_path):
    config = tiny_config(imitation_weight=1.0, imitation_after=2, total_env_steps=4 * 8 * 5)
    straight, resumed = straight_and_resumed(config, tmp_path, teacher_env)
    for name, weights in straight["model"].items():
        assert torch.equal(weights, resumed["model"][name]), name


def test_the_imitation_term_logs_its_loss_share_and_agreement(tmp_path):
    train(tiny_config(imitation_weight=1.0, imitation_after=0, curriculum=False), WORLD, tmp_path / "run",
          env_factory=teacher_env)
    with open(tmp_path / "run" / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        assert 0.0 < float(row["imitation_share"]) <= 1.0
        assert float(row["imitation_loss"]) > 0.0 and 0.0 <= float(row["imitation_agreement"]) <= 1.0


def test_the_term_starts_at_its_update_and_the_updates_before_are_plain_mappo(tmp_path):
    settings = dict(total_env_steps=4 * 8 * 6, curriculum=False, imitation_after=0)
    train(tiny_config(**settings), WORLD, tmp_path / "ppo", env_factory=teacher_env)
    train(tiny_config(**settings, imitation_weight=1.0, imitation_from_update=4), WORLD, tmp_path / "late",
          env_factory=teacher_env)
    with open(tmp_path / "late" / "metrics.csv") as handle:
        rows = {int(row["update"]): row for row in csv.DictReader(handle)}
    with open(tmp_path / "ppo" / "metrics.csv") as handle:
        plain = {int(row["update"]): row for row in csv.DictReader(handle)}
    for update in (1, 2, 3):
        assert rows[update]["imitation_share"] == "", update  # metrics.csv writes NaN as an empty cell
        # Without the term the run is the plain one, update for update.
        assert rows[update]["policy_loss"] == plain[update]["policy_loss"], update
    for update in (4, 5, 6):
        assert 0.0 < float(rows[update]["imitation_share"]) <= 1.0, update
        assert float(rows[update]["imitation_loss"]) > 0.0, update
    assert rows[4]["policy_loss"] != plain[4]["policy_loss"]


def test_a_run_whose_term_starts_late_resumes_bit_identically(tmp_path):
    config = tiny_config(imitation_weight=1.0, imitation_after=2, imitation_from_update=4,
                         total_env_steps=4 * 8 * 5)
    straight, resumed = straight_and_resumed(config, tmp_path, teacher_env)
    for name, weights in straight["model"].items():
        assert torch.equal(weights, resumed["model"][name]), name


def test_imitation_without_a_teacher_env_or_with_another_trainer_is_refused(tmp_path):
    plain = lambda world, batch_size: make_env(load_config("piloc"), batch_size, world=world, maps=MAPS)  # noqa: E731
    with pytest.raises(ValueError, match="plans no goal hint"):
        train(tiny_config(imitation_weight=1.0), WORLD, tmp_path / "run", env_factory=plain)
    with pytest.raises(ConfigError, match="imitation_weight=1.0 is for algo=mappo"):
        train_config(load_config("piloc", ["algo=qmix", "train.imitation_weight=1"]))
    with pytest.raises(ConfigError, match="imitation_after"):
        train_config(load_config("piloc", ["train.imitation_after=-1"]))
    with pytest.raises(ConfigError, match="imitation_from_update=5 starts an imitation term, but"):
        train_config(load_config("piloc", ["train.imitation_from_update=5"]))
    with pytest.raises(ConfigError, match="imitation_from_update"):
        train_config(load_config("piloc", ["train.imitation_weight=1", "train.imitation_from_update=-1"]))
    assert replace(tiny_config(), imitation_weight=0.0).validate().imitation_weight == 0.0


def shown_inputs(net, seed=2):
    """A model of ``net`` and its inputs for a small batch past SHOWN_FROM, some agents shown the planner's move."""
    from test_goal_hint import fresh_env

    from piloc.train.egocentric import EgocentricActorCritic

    env = fresh_env(WORLD, 3)
    observation = env.reset(seed=seed)
    for _ in range(8):
        observation, *_ = env.step(env.goal_hint.moves)
    model = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, net)
    inputs = model.prepare(observation["grid"], observation["pheromone"], goal_hint=observation["goal_hint"])
    shown = inputs["hint_shown"][..., 0] > 0                                             # [E, U]
    assert bool(shown.any()) and bool((~shown).any())
    return model, inputs, shown


def test_hint_weight_imitation_leaves_the_values_and_reaches_only_the_planner_hint_weight():
    from test_goal_hint import SWITCH_NET

    from piloc.train.imitation import hint_weight_log_probs

    model, inputs, _ = shown_inputs(SWITCH_NET)
    logits = model.logits_of(inputs)
    imitated = hint_weight_log_probs(model, inputs, logits)
    torch.testing.assert_close(imitated, torch.log_softmax(logits, dim=-1))
    labels = torch.where(inputs["hint_shown"][..., 0] > 0, inputs["hint"].argmax(-1), NO_LABEL)
    loss, _ = imitation_loss(imitated, labels)
    loss.backward()
    moved = {name for name, p in model.named_parameters() if p.grad is not None and bool(p.grad.abs().sum() > 0)}
    assert moved == {"actor.goal_hint_weight"}
    assert float(model.actor.goal_hint_weight.grad) < 0, "the planner's move is the label: trust in it rises"


def test_a_run_that_imitates_with_the_hint_weight_alone_trusts_the_planner_more(tmp_path):
    from test_goal_hint import SHOWN_FROM, SWITCH_NET, fresh_env

    net = replace(SWITCH_NET, egocentric=replace(SWITCH_NET.egocentric, plan_hint_fresh=True))
    settings = dict(network=net, total_env_steps=4 * 8 * 8, curriculum=False, imitation_after=SHOWN_FROM)
    train(tiny_config(**settings), WORLD, tmp_path / "ppo", env_factory=fresh_env)
    train(tiny_config(**settings, imitation_weight=5.0, imitation_teaches="hint-weight"), WORLD,
          tmp_path / "weight", env_factory=fresh_env)
    plain = torch.load(tmp_path / "ppo" / "checkpoint.pt", weights_only=False)["model"]
    taught = torch.load(tmp_path / "weight" / "checkpoint.pt", weights_only=False)["model"]
    start = SWITCH_NET.egocentric.plan_hint_bias
    rise, plain_rise = float(taught["actor.goal_hint_weight"]) - start, float(plain["actor.goal_hint_weight"]) - start
    # Adam moves one scalar by about lr per optimiser step at most (8 updates x 2 epochs x
    # 2 minibatches); the imitation term, five times PPO's loss, steers nearly all of it upwards.
    largest = tiny_config().lr * 8 * 2 * 2
    assert rise > 0.75 * largest and rise > plain_rise, (rise, plain_rise, largest)


def test_hint_weight_imitation_needs_a_weight_and_a_flagged_hint():
    with pytest.raises(ConfigError, match="imitation_teaches=hint-weight names what an imitation term trains"):
        train_config(load_config("piloc", ["model=egocentric-lean-goal-fresh",
                                           "train.imitation_teaches=hint-weight"]))
    with pytest.raises(ConfigError, match="only model=egocentric with plan_hint_flag=true"):
        train_config(load_config("piloc", ["train.imitation_weight=1", "train.imitation_teaches=hint-weight"]))
    with pytest.raises(ConfigError, match="imitation_teaches"):
        train_config(load_config("piloc", ["train.imitation_teaches=network"]))
    taught = train_config(load_config("piloc", ["model=egocentric-lean-goal-fresh", "train.imitation_weight=1",
                                                "train.imitation_teaches=hint-weight"]))
    assert taught.imitation_teaches == "hint-weight"


def head_net():
    from test_goal_hint import SWITCH_NET

    return replace(SWITCH_NET, egocentric=replace(SWITCH_NET.egocentric, plan_hint_fresh=True,
                                                  plan_hint_late_head=True))


LATE_HEAD = {"actor.out_late.weight", "actor.out_late.bias", "actor.goal_hint_weight"}


def test_a_late_head_plays_the_shown_samples_and_its_gradient_stops_at_the_features():
    model, inputs, shown = shown_inputs(head_net())
    with torch.no_grad():
        model.actor.out_late.bias.copy_(torch.tensor([0.3, -0.2, 0.1, 0.5]))  # tell the two heads apart
    logits = model.logits_of(inputs)
    actor, hint = model.actor, inputs["hint"]
    hidden = actor.features(*model._actor_inputs(inputs)).reshape(*hint.shape[:2], -1)
    early = feat.apply_mask(actor.out(hidden) + actor.hint_weight * hint, inputs["mask"])
    late = feat.apply_mask(actor.out_late(hidden) + actor.goal_hint_weight * hint, inputs["mask"])
    torch.testing.assert_close(logits[shown], late[shown])
    torch.testing.assert_close(logits[~shown], early[~shown])

    def moved_by(samples):
        model.zero_grad(set_to_none=True)
        (-torch.log_softmax(model.logits_of(inputs), -1)[samples][..., 0]).sum().backward()
        return {name for name, p in model.named_parameters() if p.grad is not None and bool(p.grad.abs().sum() > 0)}

    assert moved_by(shown) == LATE_HEAD, "the late samples' loss moves the late head alone"
    assert not moved_by(~shown) & LATE_HEAD, "the early samples' loss never reaches the late head"


def test_policy_loss_averages_over_the_kept_samples_only():
    from piloc.train.mappo import policy_loss

    new, old = torch.log(torch.tensor([0.5, 0.2, 0.9])), torch.log(torch.tensor([0.4, 0.4, 0.9]))
    advantages, kept = torch.tensor([1.0, -2.0, 3.0]), torch.tensor([True, False, True])
    loss, ratio = policy_loss(new, old, advantages, 0.2, kept)
    surrogate = torch.minimum(ratio * advantages, ratio.clamp(0.8, 1.2) * advantages)
    torch.testing.assert_close(loss, -(surrogate[0] + surrogate[2]) / 2)
    torch.testing.assert_close(policy_loss(new, old, advantages, 0.2)[0], -surrogate.mean())
    assert float(policy_loss(new, old, advantages, 0.2, torch.zeros(3, dtype=torch.bool))[0]) == 0.0


def test_with_a_late_head_and_imitation_replacing_ppo_the_term_never_moves_the_early_plays_weights(tmp_path):
    from test_goal_hint import SHOWN_FROM, fresh_env

    # Two first updates from the same start and rollout, the imitation term's weight
    # 1 and 0.01: every weight but the late head's must come out bit-identical
    # (gradient, clipping and Adam step alike), and the late head's must not.
    settings = dict(network=head_net(), total_env_steps=4 * 8 * 1, curriculum=False, imitation_after=SHOWN_FROM,
                    imitation_replaces_ppo=True)
    after = {}
    for weight in (1.0, 0.01):
        train(tiny_config(**settings, imitation_weight=weight), WORLD, tmp_path / str(weight), env_factory=fresh_env)
        after[weight] = torch.load(tmp_path / str(weight) / "checkpoint.pt", weights_only=False)["model"]
    with open(tmp_path / "1.0" / "metrics.csv") as handle:
        assert float(next(csv.DictReader(handle))["imitation_share"]) > 0
    for name, weights in after[1.0].items():
        same = torch.equal(weights, after[0.01][name])
        assert same != (name in LATE_HEAD), name


def test_a_late_head_needs_the_flag_and_imitation_replacing_ppo_needs_a_term():
    from piloc.train.config import EgocentricModelConfig

    with pytest.raises(ConfigError, match="plan_hint_late_head=true gives the samples shown"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="frontier-goal", plan_hint_bias=2.0,
                              plan_hint_from=6, plan_hint_late_head=True).validate()
    with pytest.raises(ConfigError, match="imitation_replaces_ppo=true leaves the imitated samples out"):
        train_config(load_config("piloc", ["model=egocentric-lean-goal-head", "train.imitation_replaces_ppo=true"]))
    head = train_config(load_config("piloc", ["model=egocentric-lean-goal-head", "train.imitation_weight=1",
                                              "train.imitation_replaces_ppo=true"]))
    assert head.network.egocentric.plan_hint_late_head and head.network.egocentric.plan_hint_fresh


def test_a_late_head_run_resumes_bit_identically_and_its_file_plays(tmp_path):
    from test_goal_hint import SHOWN_FROM, fresh_env

    from piloc.eval.policies import CheckpointPolicy, env_options

    config = tiny_config(network=head_net(), imitation_weight=1.0, imitation_after=SHOWN_FROM,
                         imitation_replaces_ppo=True, curriculum=False, total_env_steps=4 * 8 * 5)
    straight, resumed = straight_and_resumed(config, tmp_path, fresh_env)
    for name, weights in straight["model"].items():
        assert torch.equal(weights, resumed["model"][name]), name
    played = CheckpointPolicy(str(next(tmp_path.rglob("policy.pt"))), seed=0)
    assert env_options(played) == {"goal_hint": True, "goal_hint_from": SHOWN_FROM, "goal_hint_fresh": True,
                                   "goal_hint_frontier_only": False}
    env = fresh_env(WORLD, 2)
    observation = env.reset(seed=1)
    for _ in range(2 * SHOWN_FROM):
        actions = played.act(observation, env)
        assert actions.shape == (2, WORLD.n_agents) and bool(((actions >= 0) & (actions < 4)).all())
        observation, *_ = env.step(actions)


def test_with_a_frontier_only_hint_the_late_head_plays_exactly_the_labelled_samples():
    """model=egocentric-lean-frontier-head: imitation labels every sample its late head plays, so with
    imitation_replaces_ppo PPO trains none of them; agents walking to a stale cell stay with the early play."""
    from test_goal_hint import SHOWN_FROM

    from piloc.train.egocentric import EgocentricActorCritic

    config = load_config("piloc", ["model=egocentric-lean-frontier-head",
                                   f"train.network.egocentric.plan_hint_from={SHOWN_FROM}"])
    env = make_env(config, 16, autoreset=False)
    observation = env.reset(seed=5)
    model = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, train_config(config).network)
    late_head = stale = 0
    for t in range(env.sim.config.max_steps):
        inputs = model.prepare(observation["grid"], observation["pheromone"], goal_hint=observation["goal_hint"])
        played_late = inputs["hint_shown"][..., 0] > 0                                    # [B, U]
        labelled = teacher_labels(env, SHOWN_FROM) != NO_LABEL
        assert torch.equal(played_late, labelled), t
        running = (env.sim.step_count == t)[:, None]
        late_head += int((running & played_late).sum())
        stale += int((running & (env.goal_hint.planner.goals()[..., 0] >= 0) & ~played_late & (t >= SHOWN_FROM)).sum())
        observation, *_ = env.step(env.goal_hint.moves)
    assert late_head > 500 and stale > 0, (late_head, stale)
