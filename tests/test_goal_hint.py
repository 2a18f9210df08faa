"""The Frontier goal hint (``model=egocentric-lean-goal``): the Frontier planner's next move, run beside the policy."""

from dataclasses import replace

import pytest
import torch
from small_world import MAPS, TINY_NET, WORLD, straight_and_resumed
from test_train import tiny_config

from piloc.cli.eval import record_scenario
from piloc.config import ConfigError, load_config, train_config
from piloc.env import AGENT_OBSERVATION_KEYS, OBSERVATION_KEYS
from piloc.env.build import make_env
from piloc.eval.config import eval_config
from piloc.eval.policies import CheckpointPolicy, FrontierBaseline, env_options
from piloc.eval.runner import evaluate
from piloc.train.config import EgocentricModelConfig
from piloc.train.features import MASKED_LOGIT
from piloc.train.imitation import NO_LABEL, teacher_labels
from piloc.train.mappo import train
from piloc.train.policy import load_policy

GOAL = ["model=egocentric-lean-goal"]
GOAL_NET = replace(TINY_NET, egocentric=replace(TINY_NET.egocentric, plan_hint=True, plan_hint_bias=2.0,
                                                plan_hint_source="frontier-goal"))


def goal_env(world, batch_size, autoreset=True):
    return make_env(load_config("piloc", GOAL), batch_size, world=world, maps=MAPS, autoreset=autoreset)


def test_following_the_goal_hint_is_the_frontier_baseline_step_for_step_across_auto_resets():
    guided = goal_env(WORLD, 4)
    plain = make_env(load_config("piloc"), 4, world=WORLD, maps=MAPS)
    assert "goal_hint" not in plain.reset(seed=7), "only a model that reads it makes the env plan hints"
    observation = guided.reset(seed=7)
    frontier = FrontierBaseline()
    frontier.reset(plain, torch.ones(4, dtype=torch.uint8))
    episodes_ended = 0
    for _ in range(3 * WORLD.max_steps):
        hint = observation["goal_hint"]
        assert hint.shape == (4, WORLD.n_agents, 4) and hint.dtype == torch.float32
        assert bool(((hint.sum(dim=-1) == 0) | (hint.sum(dim=-1) == 1)).all()), "one-hot, or zeros without a goal"
        expected = frontier.act(None, plain)
        torch.testing.assert_close(hint.argmax(dim=-1).to(expected.dtype), expected, rtol=0, atol=0)
        observation, _, terminated, truncated, info = guided.step(hint.argmax(dim=-1))
        _, _, plain_terminated, plain_truncated, plain_info = plain.step(expected)
        assert torch.equal(terminated, plain_terminated) and torch.equal(truncated, plain_truncated)
        assert torch.equal(info["targets_found"], plain_info["targets_found"])
        done = terminated | truncated
        if bool(done.any()):
            frontier.reset(plain, done.to(torch.uint8))
            episodes_ended += int(done.sum())
    assert episodes_ended >= 4, "auto-resets happened, and the hint planned the new episodes from their start"


def test_an_ended_episodes_final_observation_holds_the_hint_planned_on_its_final_state():
    guided = goal_env(WORLD, 4)
    # The yardstick stops at the end, so its planner reads the final state.
    plain = make_env(load_config("piloc"), 4, world=WORLD, maps=MAPS, autoreset=False)
    observation = guided.reset(seed=9)
    frontier = FrontierBaseline()
    frontier.reset(plain, torch.ones(4, dtype=torch.uint8))
    plain.reset(seed=9)
    finals = turned = 0
    for _ in range(WORLD.max_steps):
        moves = observation["goal_hint"].argmax(dim=-1)
        observation, _, _, _, info = guided.step(moves)
        plain.step(frontier.act(None, plain))
        if "final" not in info:
            continue
        ids = info["final"]["env_ids"]
        expected = frontier.act(None, plain)[ids]                    # planned on the final state
        final_hint = info["final"]["observation"]["goal_hint"]
        has_goal = final_hint.sum(dim=-1) == 1
        assert torch.equal(final_hint.argmax(dim=-1)[has_goal], expected[has_goal].to(torch.int64))
        finals += len(ids)
        turned += int((final_hint.argmax(dim=-1) != moves[ids])[has_goal].sum())
        break
    assert finals >= 1, "an episode ended within max_steps"
    assert turned >= 1, "some final hint differs from the move just made, so a one-step-old hint would fail here"


def test_the_observation_key_lists_name_every_entry_the_env_gives():
    # The wrappers, the rollout storage and the replay buffer copy the entries these lists
    # name: an entry missing from them would be dropped without a word.
    for env in (goal_env(WORLD, 2), make_env(load_config("piloc-ph"), 2, world=replace(WORLD, pheromone_observation=False),
                                             maps=MAPS)):
        observation = env.reset(seed=1)
        assert set(observation) <= set(OBSERVATION_KEYS)
        assert set(observation) - {"state"} <= set(AGENT_OBSERVATION_KEYS)
    assert "goal_hint" in goal_env(WORLD, 2).reset(seed=1)


def test_the_goal_hint_round_trips_with_the_env_state():
    env = goal_env(WORLD, 2)
    env.reset(seed=3)
    for t in range(9):
        env.step(torch.full((2, WORLD.n_agents), t % 4, dtype=torch.int32))
    saved = env.state_dict()
    assert set(saved["goal_hint"]) == {"planner", "hint", "moves"}
    other = goal_env(WORLD, 2)
    other.reset(seed=11)
    other.load_state_dict(saved)
    assert torch.equal(other.observation["goal_hint"], env.observation["goal_hint"])
    for _ in range(12):
        moves = env.observation["goal_hint"].argmax(dim=-1)
        env.step(moves)
        other.step(moves)
        assert torch.equal(env.observation["goal_hint"], other.observation["goal_hint"])
    del saved["goal_hint"]
    with pytest.raises(ValueError, match="no goal-hint planner state"):
        other.load_state_dict(saved)


def test_a_restart_plans_the_restarted_worlds_and_leaves_the_others_planner_untouched():
    restarted, untouched = goal_env(WORLD, 4), goal_env(WORLD, 4)
    restarted.reset(seed=5)
    untouched.reset(seed=5)
    for _ in range(7):
        moves = restarted.observation["goal_hint"].argmax(dim=-1)
        restarted.step(moves)
        untouched.step(moves)
    mask = torch.tensor([True, False, True, False])
    restarted.restart(mask)
    keep = ~mask
    after, before = restarted.goal_hint.state_dict(), untouched.goal_hint.state_dict()
    assert torch.equal(after["hint"][keep], before["hint"][keep])
    assert torch.equal(after["planner"]["plans"][keep], before["planner"]["plans"][keep])
    searches = restarted.goal_hint.planner.search.rows_state(keep)["searches"]
    assert torch.equal(searches, untouched.goal_hint.planner.search.rows_state(keep)["searches"]), \
        "the others' search scratch is the last step's"
    # Following the hints on, the others play on as if no world had restarted.
    for _ in range(2 * WORLD.max_steps // 3):
        hints = restarted.observation["goal_hint"].argmax(dim=-1)
        assert torch.equal(hints[keep], untouched.observation["goal_hint"].argmax(dim=-1)[keep])
        restarted.step(hints)
        untouched.step(untouched.observation["goal_hint"].argmax(dim=-1))


def test_the_goal_hint_model_reads_the_observations_hint_and_refuses_an_observation_without_one():
    policy_env = goal_env(WORLD, 3)
    observation = policy_env.reset(seed=1)
    network = train_config(load_config("piloc", GOAL)).network
    assert network.egocentric.plan_hint_source == "frontier-goal"
    from piloc.train.models import build_model

    model = build_model(network, observation, WORLD.pheromone_max)
    inputs = model.prepare(observation["grid"], observation["pheromone"], goal_hint=observation["goal_hint"])
    assert torch.equal(inputs["hint"], observation["goal_hint"])
    # The hint is an input: another hint gives other logits.
    other = observation["goal_hint"].roll(1, dims=-1)
    assert not torch.equal(model.logits(observation["grid"], observation["pheromone"], observation["goal_hint"]),
                           model.logits(observation["grid"], observation["pheromone"], other))
    with pytest.raises(ValueError, match="has no 'goal_hint'"):
        model.prepare(observation["grid"], observation["pheromone"])


def test_the_goal_hint_source_needs_the_hint_and_is_one_of_two():
    with pytest.raises(ConfigError, match="needs plan_hint=true"):
        EgocentricModelConfig(plan_hint_source="frontier-goal").validate()
    with pytest.raises(ConfigError, match="plan_hint_source"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="teammate").validate()


def test_a_goal_hint_model_trains_resumes_exactly_and_its_policy_file_plays_on_the_hint(tmp_path):
    config = tiny_config(network=GOAL_NET, total_env_steps=4 * 8 * 6)
    straight, resumed = straight_and_resumed(config, tmp_path, goal_env)
    for name, weight in straight["model"].items():
        assert torch.equal(weight, resumed["model"][name]), name
    for name, tensor in straight["env"]["goal_hint"]["planner"].items():
        assert torch.equal(tensor, resumed["env"]["goal_hint"]["planner"][name]), name

    policy = load_policy(tmp_path / "straight" / "policy.pt")
    assert policy.model.hint_source == "frontier-goal"
    observation = goal_env(WORLD, 3).reset(seed=0)
    assert policy.act(observation, deterministic=True).shape == (3, WORLD.n_agents)
    with pytest.raises(ValueError, match="has no 'goal_hint'"):
        policy.act({key: value for key, value in observation.items() if key != "goal_hint"})
    # The evaluator gives a policy that reads the hint an env that plans it, whatever the experiment's model.
    played = CheckpointPolicy(str(tmp_path / "straight" / "policy.pt"), seed=0)
    assert played.reads_goal_hint
    config = load_config("piloc", ["eval.scenarios=3", "eval.max_steps=20"])
    assert train_config(config).network.egocentric.plan_hint_source == "own-map"
    result = evaluate(config, played, eval_config(config, seed=0))
    assert len(result.episodes["success"]) == 3
    # piloc render plays it too (it builds its own one-world env).
    frames, summary = record_scenario(config, played, eval_config(config, seed=0), scenario=1)
    assert len(frames) == summary["steps"] + 1


@pytest.mark.parametrize("algo", ["masac", "qmix"])
def test_offpolicy_learners_replay_the_goal_hint_they_acted_on(tmp_path, algo):
    from test_offpolicy import offpolicy_config

    train(offpolicy_config(algo, network=GOAL_NET), WORLD, tmp_path, env_factory=goal_env)
    saved = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    stored = saved["replay"]["observation"]["goal_hint"]                  # [capacity, B, U, 4]
    rows = min(saved["replay"]["rows_written"], stored.shape[0])
    assert saved["learner"]["gradient_steps"] > 0, "the run learned from replayed hints"
    sums = stored[:rows].sum(dim=-1)
    assert bool(((sums == 0) | (sums == 1)).all()) and bool((sums == 1).any()), "one-hot hints were stored"


# --- plan_hint_from: the hint shown only late in an episode (model=egocentric-lean-goal-late) ---

SHOWN_FROM = 6


def late_env(world, batch_size, shown_from=SHOWN_FROM, autoreset=True):
    config = load_config("piloc", ["model=egocentric-lean-goal-late",
                                   f"train.network.egocentric.plan_hint_from={shown_from}"])
    return make_env(config, batch_size, world=world, maps=MAPS, autoreset=autoreset)


def test_a_late_hint_is_zeros_before_its_step_and_the_full_hint_from_it_on_across_auto_resets():
    late, full = late_env(WORLD, 4), goal_env(WORLD, 4)
    assert late.goal_hint.shown_from == SHOWN_FROM and full.goal_hint.shown_from == 0
    late_observation, full_observation = late.reset(seed=5), full.reset(seed=5)
    hidden = shown = restarted_hidden = 0
    for _ in range(3 * WORLD.max_steps):
        steps = late.sim.step_count
        assert torch.equal(steps, full.sim.step_count)
        early = steps < SHOWN_FROM                                                   # [B]
        # The planner plans every step, shown or not: the moves are the full hint's.
        assert torch.equal(late.goal_hint.moves, full.goal_hint.moves)
        assert torch.equal(full_observation["goal_hint"].argmax(-1)[full_observation["goal_hint"].sum(-1) > 0],
                           full.goal_hint.moves[full_observation["goal_hint"].sum(-1) > 0])
        assert bool((late_observation["goal_hint"][early] == 0).all()), "nothing shown before the step"
        assert torch.equal(late_observation["goal_hint"][~early], full_observation["goal_hint"][~early])
        hidden += int((early[:, None] & (full_observation["goal_hint"].sum(-1) > 0)).sum())
        shown += int((late_observation["goal_hint"][~early].sum(-1) > 0).sum())
        moves = full.goal_hint.moves
        late_observation, _, terminated, truncated, _ = late.step(moves)
        full_observation, *_ = full.step(moves)
        done = terminated | truncated
        restarted_hidden += int((done[:, None] & (late_observation["goal_hint"].sum(-1) == 0)
                                 & (full_observation["goal_hint"].sum(-1) > 0)).sum())
    assert hidden > 0 and shown > 0, "both halves of the episode were seen"
    assert restarted_hidden > 0, "a restarted episode's first hint is hidden again"


def test_imitation_labels_read_the_planners_moves_even_where_the_hint_is_hidden():
    env = late_env(WORLD, 3)
    env.reset(seed=2)
    labelled = 0
    for _ in range(WORLD.max_steps):
        labels = teacher_labels(env, after=2)                                      # [B, U]
        early = env.sim.step_count < SHOWN_FROM
        mine = labels != NO_LABEL
        assert torch.equal(labels[mine], env.goal_hint.moves[mine])
        labelled += int((mine & early[:, None]).sum())
        env.step(env.goal_hint.moves)
    assert labelled > 0, "labels were given at steps 2-5, before the hint is shown"


def test_a_late_hint_round_trips_and_a_state_saved_before_moves_were_kept_still_loads():
    env = late_env(WORLD, 2)
    env.reset(seed=4)
    for t in range(SHOWN_FROM + 2):
        env.step(torch.full((2, WORLD.n_agents), t % 4, dtype=torch.int32))
    saved = env.state_dict()
    other = late_env(WORLD, 2)
    other.reset(seed=8)
    other.load_state_dict(saved)
    assert torch.equal(other.goal_hint.moves, env.goal_hint.moves)
    assert torch.equal(other.observation["goal_hint"], env.observation["goal_hint"])
    # Older run states have no "moves"; they showed every hint, so the moves are the hints' argmax.
    full = goal_env(WORLD, 2)
    full.reset(seed=4)
    old = full.state_dict()
    expected = full.goal_hint.moves.clone()
    del old["goal_hint"]["moves"]
    full.goal_hint.moves.zero_()
    full.load_state_dict(old)
    shown = full.observation["goal_hint"].sum(-1) > 0
    assert torch.equal(full.goal_hint.moves[shown], expected[shown])


def test_a_late_hint_model_reads_the_own_map_hint_until_the_goal_hint_is_shown():
    from piloc.train import plan_hint as planning
    from piloc.train.egocentric import EgocentricActorCritic
    from piloc.train.features import agent_cells

    net = replace(GOAL_NET, egocentric=replace(GOAL_NET.egocentric, plan_hint_from=SHOWN_FROM))
    env = late_env(WORLD, 3)
    observation = env.reset(seed=6)
    model = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, net)
    assert model.hint_from == SHOWN_FROM
    early = late = 0
    for _ in range(2 * SHOWN_FROM):
        grid = observation["grid"]
        flat = grid.reshape(-1, *grid.shape[2:])
        rows, cols = agent_cells(flat[:, 2])
        own = planning.plan_hints(flat, torch.stack([rows, cols], 1).to(torch.int32)).reshape(3, WORLD.n_agents, 4)
        hint = model.prepare(grid, observation["pheromone"], goal_hint=observation["goal_hint"])["hint"]
        shown = observation["goal_hint"].sum(-1) > 0                                   # [B, U]
        assert torch.equal(hint[shown], observation["goal_hint"][shown])
        assert torch.equal(hint[~shown], own[~shown])
        early += int((~shown).sum())
        late += int(shown.sum())
        observation, *_ = env.step(env.goal_hint.moves)
    assert early > 0 and late > 0
    # A model that shows the goal hint from step 0 keeps reading exactly the observation's.
    always = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, GOAL_NET)
    hidden = torch.zeros_like(observation["goal_hint"])
    assert torch.equal(always.prepare(observation["grid"], observation["pheromone"], goal_hint=hidden)["hint"], hidden)


def fresh_env(world, batch_size, fresh=True, shown_from=SHOWN_FROM, autoreset=True, frontier_only=False):
    config = load_config("piloc", ["model=egocentric-lean-goal-late",
                                   f"train.network.egocentric.plan_hint_from={shown_from}",
                                   f"train.network.egocentric.plan_hint_fresh={str(fresh).lower()}",
                                   f"train.network.egocentric.plan_hint_frontier_only={str(frontier_only).lower()}"])
    return make_env(config, batch_size, world=world, maps=MAPS, autoreset=autoreset)


def late_moves_beside_the_fallback(fresh: bool, seed: int):
    """Play one batch of episodes in two copies of the small world alike, as the evaluator plays them (all
    from step 0, no auto-reset): a random walk, with the late-frontier fallback taking over from SHOWN_FROM
    in one copy, while the other plans the late goal hint. Counts the agent-steps the fallback takes over
    where the hint's label is and is not the fallback's move."""
    from piloc_plugins.fallback import LateFrontierPlanner

    hinted = fresh_env(WORLD, 16, fresh=fresh, autoreset=False)
    plain = make_env(load_config("piloc"), 16, world=WORLD, maps=MAPS, autoreset=False)
    hinted.reset(seed=seed)
    plain.reset(seed=seed)
    fallback = LateFrontierPlanner(plain.sim, after=SHOWN_FROM)
    fallback.reset(torch.ones(16, dtype=torch.uint8))
    draws = torch.Generator().manual_seed(seed)
    same = differ = 0
    for _ in range(WORLD.max_steps):
        labels = teacher_labels(hinted, SHOWN_FROM)
        actions = fallback.override(torch.randint(0, 4, (16, WORLD.n_agents), generator=draws, dtype=torch.int32))
        taken = fallback.active()
        assert torch.equal(labels >= 0, taken), "labelled exactly where the fallback takes over"
        same += int((labels[taken] == actions[taken].to(labels.dtype)).sum())
        differ += int((labels[taken] != actions[taken].to(labels.dtype)).sum())
        _, _, terminated, truncated, _ = hinted.step(actions)
        _, _, plain_terminated, plain_truncated, _ = plain.step(actions)
        assert torch.equal(terminated, plain_terminated) and torch.equal(truncated, plain_truncated)
    return same, differ


def test_a_fresh_goal_hint_is_the_late_frontier_fallbacks_move_step_for_step():
    for seed in (5, 6):
        same, differ = late_moves_beside_the_fallback(fresh=True, seed=seed)
        assert same > 100 and differ == 0, (seed, same, differ)
    # Goals held from the episode's start (plan_hint_fresh=false) were chosen where the walk had been.
    assert late_moves_beside_the_fallback(fresh=False, seed=6)[1] > 0


def test_a_frontier_only_hint_is_shown_exactly_to_the_agents_the_late_frontier_fallback_takes_over():
    """On real 60x60 dungeon maps, where late in long episodes agents run out of frontiers (the small
    world's team finds its targets before that), as the evaluator plays them: all from step 0, no auto-reset."""
    from piloc_plugins.fallback import LateFrontierPlanner

    late = [f"train.network.egocentric.plan_hint_from={SHOWN_FROM}"]
    hinted = make_env(load_config("piloc", ["model=egocentric-lean-frontier-head", *late]), 16, autoreset=False)
    plain = make_env(load_config("piloc"), 16, autoreset=False)
    assert hinted.goal_hint.frontier_only and hinted.goal_hint.fresh
    observation = hinted.reset(seed=5)
    plain.reset(seed=5)
    fallback = LateFrontierPlanner(plain.sim, after=SHOWN_FROM)
    fallback.reset(torch.ones(16, dtype=torch.uint8))
    draws = torch.Generator().manual_seed(5)
    shown_steps = stale_goal_steps = 0
    for t in range(hinted.sim.config.max_steps):
        actions = fallback.override(torch.randint(0, 4, (16, 2), generator=draws, dtype=torch.int32))
        taken = fallback.active()
        shown = observation["goal_hint"].sum(-1) > 0                                     # [B, U]
        assert torch.equal(shown, taken), "shown where, and only where, the fallback walks an agent to a frontier"
        assert torch.equal(observation["goal_hint"].argmax(-1)[shown], actions[shown].to(torch.int64))
        # Late agents of running episodes whose planner walks to a stale cell: the any-goal hint shows them its move.
        running_late = (hinted.sim.step_count == t)[:, None] & (t >= SHOWN_FROM)
        stale_goal_steps += int((running_late & (hinted.goal_hint.planner.goals()[..., 0] >= 0) & ~shown).sum())
        shown_steps += int((running_late & shown).sum())
        observation, *_ = hinted.step(actions)
        plain.step(actions)
        assert torch.equal(plain.sim.step_count, hinted.sim.step_count)
    assert shown_steps > 1000 and stale_goal_steps >= 10, (shown_steps, stale_goal_steps)


def test_a_frontier_only_hint_needs_a_step_to_be_shown_from_and_policy_files_record_it(tmp_path):
    with pytest.raises(ConfigError, match="plan_hint_frontier_only=true shows the planner's move late"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="frontier-goal",
                              plan_hint_frontier_only=True).validate()
    from piloc.env.goal_hint import GoalHint

    with pytest.raises(ValueError, match="frontier-only goal hint .* needs shown_from above 0"):
        GoalHint(goal_env(WORLD, 2).sim, shown_from=0, frontier_only=True)
    shipped = train_config(load_config("piloc", ["model=egocentric-lean-frontier-head"])).network.egocentric
    assert shipped.plan_hint_frontier_only and shipped.plan_hint_late_head and shipped.plan_hint_from == 75
    net = replace(GOAL_NET, egocentric=replace(GOAL_NET.egocentric, plan_hint_from=SHOWN_FROM, plan_hint_fresh=True,
                                               plan_hint_frontier_only=True))
    train(tiny_config(network=net, total_env_steps=4 * 8 * 2), WORLD, tmp_path / "frontier-only",
          env_factory=lambda world, batch_size: fresh_env(world, batch_size, frontier_only=True))
    played = CheckpointPolicy(str(tmp_path / "frontier-only" / "policy.pt"), seed=0)
    assert env_options(played) == {"goal_hint": True, "goal_hint_from": SHOWN_FROM, "goal_hint_fresh": True,
                                   "goal_hint_frontier_only": True}
    config = load_config("piloc", ["eval.scenarios=3", "eval.max_steps=20"])
    assert make_env(config, 2, world=WORLD, maps=MAPS, **env_options(played)).goal_hint.frontier_only
    from types import SimpleNamespace
    any_goal = SimpleNamespace(reads_goal_hint=True, goal_hint_from=SHOWN_FROM, goal_hint_fresh=True,
                               goal_hint_frontier_only=False)
    with pytest.raises(ValueError, match="shown only where its goal is a frontier .* play them separately"):
        env_options(played, any_goal)


def test_a_fresh_hint_needs_a_step_to_be_shown_from_and_policy_files_record_it(tmp_path):
    with pytest.raises(ConfigError, match="plan_hint_fresh=true makes the planner choose its goals afresh"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="frontier-goal", plan_hint_fresh=True).validate()
    from piloc.env.goal_hint import GoalHint

    with pytest.raises(ValueError, match="needs shown_from above 0"):
        GoalHint(goal_env(WORLD, 2).sim, shown_from=0, fresh=True)
    shipped = train_config(load_config("piloc", ["model=egocentric-lean-goal-fresh"])).network.egocentric
    assert shipped.plan_hint_fresh and shipped.plan_hint_flag and shipped.plan_hint_from == 75
    net = replace(GOAL_NET, egocentric=replace(GOAL_NET.egocentric, plan_hint_from=SHOWN_FROM, plan_hint_fresh=True))
    train(tiny_config(network=net, total_env_steps=4 * 8 * 2), WORLD, tmp_path / "fresh",
          env_factory=lambda world, batch_size: fresh_env(world, batch_size))
    played = CheckpointPolicy(str(tmp_path / "fresh" / "policy.pt"), seed=0)
    assert env_options(played) == {"goal_hint": True, "goal_hint_from": SHOWN_FROM, "goal_hint_fresh": True,
                                   "goal_hint_frontier_only": False}
    config = load_config("piloc", ["eval.scenarios=3", "eval.max_steps=20"])
    assert make_env(config, 2, world=WORLD, maps=MAPS, **env_options(played)).goal_hint.fresh
    from types import SimpleNamespace
    held = SimpleNamespace(reads_goal_hint=True, goal_hint_from=SHOWN_FROM, goal_hint_fresh=False)
    with pytest.raises(ValueError, match="play them separately"):
        env_options(played, held)


def test_plan_hint_from_needs_the_frontier_goal_and_an_episode_step():
    with pytest.raises(ConfigError, match="needs plan_hint_source=frontier-goal"):
        EgocentricModelConfig(plan_hint=True, plan_hint_from=75).validate()
    with pytest.raises(ConfigError, match="plan_hint_from"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="frontier-goal", plan_hint_from=-1).validate()
    with pytest.raises(ConfigError, match="an integer >= 0; got -3"):
        make_env(load_config("piloc", GOAL), 2, world=WORLD, maps=MAPS, goal_hint_from=-3)


def test_a_late_hint_policy_file_tells_the_evaluator_from_which_step_to_show_it(tmp_path):
    net = replace(GOAL_NET, egocentric=replace(GOAL_NET.egocentric, plan_hint_from=SHOWN_FROM))
    train(tiny_config(network=net, total_env_steps=4 * 8 * 2), WORLD, tmp_path, env_factory=late_env)
    played = CheckpointPolicy(str(tmp_path / "policy.pt"), seed=0)
    assert played.reads_goal_hint and played.goal_hint_from == SHOWN_FROM
    assert env_options(played) == {"goal_hint": True, "goal_hint_from": SHOWN_FROM, "goal_hint_fresh": False,
                                   "goal_hint_frontier_only": False}
    assert env_options(FrontierBaseline()) == {}
    assert env_options(played, FrontierBaseline()) == env_options(played)
    from types import SimpleNamespace
    earlier = SimpleNamespace(reads_goal_hint=True, goal_hint_from=0)
    with pytest.raises(ValueError, match=r"different steps \(\[0, 6\]"):
        env_options(played, earlier)
    # The experiment's own model reads no hint; the env built for the file shows it from its step.
    config = load_config("piloc", ["eval.scenarios=3", "eval.max_steps=20"])
    env = make_env(config, 2, world=WORLD, maps=MAPS, **env_options(played))
    assert env.goal_hint.shown_from == SHOWN_FROM
    result = evaluate(config, played, eval_config(config, seed=0))
    assert len(result.episodes["success"]) == 3
    # piloc render plays it too (it builds its own one-world env).
    frames, summary = record_scenario(config, played, eval_config(config, seed=0), scenario=1)
    assert len(frames) == summary["steps"] + 1


# --- plan_hint_flag: the actor reads which hint it has (model=egocentric-lean-goal-switch) ---

SWITCH_NET = replace(GOAL_NET, egocentric=replace(GOAL_NET.egocentric, plan_hint_from=SHOWN_FROM,
                                                  plan_hint_flag=True))


def test_a_flagged_actor_reads_the_shown_flag_and_weighs_each_kind_of_hint_with_its_own_weight():
    from piloc.train.egocentric import EgocentricActorCritic

    env = late_env(WORLD, 3)
    observation = env.reset(seed=6)
    model = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, SWITCH_NET)
    assert model.hint_flag
    # Silence the network's own logits, so the logits are exactly the weighted hint.
    torch.nn.init.zeros_(model.actor.out.weight)
    torch.nn.init.zeros_(model.actor.out.bias)
    with torch.no_grad():
        model.actor.hint_weight.fill_(1.5)
        model.actor.goal_hint_weight.fill_(4.0)
    early = late = 0
    for _ in range(2 * SHOWN_FROM):
        inputs = model.prepare(observation["grid"], observation["pheromone"], goal_hint=observation["goal_hint"])
        shown = observation["goal_hint"].sum(-1) > 0                                   # [B, U]
        assert torch.equal(inputs["hint_shown"][..., 0], shown.float()), "1 exactly where the planner's move is shown"
        weight = torch.where(shown, 4.0, 1.5)[..., None]
        expected = torch.where(inputs["mask"], weight * inputs["hint"], torch.full_like(inputs["hint"], MASKED_LOGIT))
        logits = model.logits_of(inputs)
        allowed = inputs["mask"]
        assert torch.allclose(logits[allowed], expected[allowed])
        early += int((~shown).sum())
        late += int(shown.sum())
        observation, *_ = env.step(env.goal_hint.moves)
    assert early > 0 and late > 0
    # The flag is an input of the hidden layer too: changing it changes the logits.
    torch.manual_seed(0)
    fresh = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, SWITCH_NET)
    inputs = fresh.prepare(observation["grid"], observation["pheromone"], goal_hint=observation["goal_hint"])
    flipped = dict(inputs, hint_shown=1.0 - inputs["hint_shown"])
    assert not torch.allclose(fresh.logits_of(inputs), fresh.logits_of(flipped))
    # Both weights learn: a step on "follow the hint" moves each one.
    loss = -(torch.log_softmax(fresh.logits_of(inputs), -1) * inputs["hint"]).sum()
    loss.backward()
    assert fresh.actor.hint_weight.grad is not None and fresh.actor.goal_hint_weight.grad is not None
    assert fresh.actor.hint_weight.grad != 0 and fresh.actor.goal_hint_weight.grad != 0
    # A local critic reads the flag as well and still gives one value per agent.
    local = EgocentricActorCritic(observation["pheromone"].shape[-1], 10.0, replace(SWITCH_NET, critic_input="local"))
    prepared = local.prepare(observation["grid"], observation["pheromone"], goal_hint=observation["goal_hint"])
    assert local.value_of(prepared).shape == (3, WORLD.n_agents)


def test_plan_hint_flag_needs_a_late_hint_and_a_hint_weight():
    with pytest.raises(ConfigError, match="needs plan_hint_from above 0"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="frontier-goal", plan_hint_bias=2.0,
                              plan_hint_flag=True).validate()
    with pytest.raises(ConfigError, match="plan_hint_bias above 0"):
        EgocentricModelConfig(plan_hint=True, plan_hint_source="frontier-goal", plan_hint_from=75,
                              plan_hint_flag=True).validate()
    shipped = train_config(load_config("piloc", ["model=egocentric-lean-goal-switch"])).network.egocentric
    assert shipped.plan_hint_flag and shipped.plan_hint_from == 75 and shipped.plan_hint_bias == 2.0


def test_a_flagged_policy_file_trains_loads_and_plays(tmp_path):
    train(tiny_config(network=SWITCH_NET, total_env_steps=4 * 8 * 2), WORLD, tmp_path, env_factory=late_env)
    played = CheckpointPolicy(str(tmp_path / "policy.pt"), seed=0)
    assert played.goal_hint_from == SHOWN_FROM
    actor = load_policy(str(tmp_path / "policy.pt")).model.actor
    assert actor.flagged and actor.goal_hint_weight.item() != 2.0, "the planner's hint weight was trained"
    config = load_config("piloc", ["eval.scenarios=3", "eval.max_steps=20"])
    result = evaluate(config, played, eval_config(config, seed=0))
    assert len(result.episodes["success"]) == 3
