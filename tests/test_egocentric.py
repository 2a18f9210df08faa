"""The egocentric model: its view kernels, its action mask, and that it runs on any map size."""

import pytest
import torch

from piloc.config import load_config
from piloc.env.build import make_env
from piloc.maps import generate_rooms
from piloc.sim.config import WorldConfig
from piloc.train import features as feat
from piloc.train import view_kernels as views
from piloc.train.config import EgocentricModelConfig, NetworkConfig
from piloc.train.egocentric import EgocentricActorCritic, HintBiasedNet, critic_scalars
from piloc.train.mappo import sample_actions

SMALL = EgocentricModelConfig(local_radius=6, local_channels=(8, 8), local_strides=(1, 2), coarse_window=9,
                              coarse_channels=(8,), coarse_strides=(2,), features=32, hidden=32)


def lived_in_observation(size=30, batch=6, steps=25, seed=3, pheromone=True):
    """A real observation some steps into an episode (maps partly known, trails, pheromone)."""
    world = WorldConfig(map_size=size, pheromone_observation=pheromone)
    env = make_env(load_config("piloc"), batch, world=world, maps=generate_rooms(8, size=size, seed=seed))
    observation = env.reset(seed=seed)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        observation, *_ = env.step(torch.randint(0, 4, (batch, 2), generator=generator))
    return {key: value.clone() for key, value in observation.items()}, env


def reference_actor_views(grid, pheromone, radius, window, block, scale):
    """The actor's views written with torch ops (features.py): the semantics the kernel must match."""
    k = grid.shape[0]
    rows, cols = feat.agent_cells(grid[:, 2])
    codes = feat.crop_around(grid, rows[:, None], cols[:, None], radius, feat.CROP_FILL)[:, 0]
    parts = [*feat.code_channels(codes[..., 0], codes[..., 1]), codes[..., 2].float() / 255]
    if pheromone is not None:
        side, l = 2 * radius + 1, pheromone.shape[-1]
        centre = torch.zeros(k, side, side)
        lo = radius - l // 2
        centre[:, lo:lo + l, lo:lo + l] = pheromone / scale
        parts.append(centre)
    planes = torch.stack(feat.code_channels(grid[:, 0], grid[:, 1]), dim=1)
    coarse = feat.block_means_around(planes, rows[:, None], cols[:, None], block, window,
                                     torch.tensor(feat.MAP_FILL))[:, 0]
    return torch.stack(parts, dim=-1), coarse


@pytest.mark.parametrize("pheromone", [True, False])
def test_the_actor_view_kernel_matches_the_torch_reference(pheromone):
    observation, _ = lived_in_observation(pheromone=pheromone)
    grid = observation["grid"].flatten(0, 1)
    window = observation["pheromone"].flatten(0, 1) if pheromone else None
    rows, cols = feat.agent_cells(grid[:, 2])
    cells = torch.stack([rows, cols], dim=1).int()
    local, coarse = views.actor_views(grid, cells, window, 7, 11, 4, 10.0)
    expected_local, expected_coarse = reference_actor_views(grid, window, 7, 11, 4, 10.0)
    torch.testing.assert_close(local, expected_local, rtol=0, atol=1e-6)
    torch.testing.assert_close(coarse, expected_coarse, rtol=0, atol=1e-6)


def test_a_coarse_block_is_the_mean_of_its_cells_with_off_grid_cells_as_obstacles():
    observation, _ = lived_in_observation()
    grid = observation["grid"][0, :1]                                               # one agent
    rows, cols = feat.agent_cells(grid[:, 2])
    cells = torch.stack([rows, cols], dim=1).int()
    _, coarse = views.actor_views(grid, cells, None, 3, 9, 4, 10.0)
    planes = torch.stack(feat.code_channels(grid[:, 0], grid[:, 1]), dim=1)[0]     # [3, N, N]
    n = grid.shape[-1]
    for bi in range(9):
        for bj in range(9):
            top, left = int(rows[0]) + 4 * (bi - 4) - 2, int(cols[0]) + 4 * (bj - 4) - 2
            cells_in = [planes[:, r, c] if 0 <= r < n and 0 <= c < n else torch.tensor(feat.MAP_FILL)
                        for r in range(top, top + 4) for c in range(left, left + 4)]
            torch.testing.assert_close(coarse[0, bi, bj], torch.stack(cells_in).mean(0), rtol=0, atol=1e-6)


def test_the_state_view_kernel_matches_the_torch_reference():
    observation, _ = lived_in_observation()
    grid, state = observation["grid"], observation["state"]
    e, u = grid.shape[:2]
    rows, cols = feat.agent_cells(grid[:, :, 2])
    cells = torch.stack([rows.reshape(-1), cols.reshape(-1)], dim=1).int()
    local, coarse = views.state_views(state, grid, cells, 5, 7, 4)
    codes = feat.crop_around(state, rows, cols, 5, (255, 255, 0, 0))
    own = feat.crop_around(grid[:, :, 2].reshape(e * u, 1, *grid.shape[-2:]), rows.reshape(-1, 1),
                           cols.reshape(-1, 1), 5, (0,))[:, 0, ..., 0].float() / 255
    expected = torch.stack([*feat.code_channels(codes[..., 0], codes[..., 1]), (codes[..., 2] == 255).float(),
                            codes[..., 3].float() / 255, own.reshape(e, u, 11, 11)], dim=-1)
    torch.testing.assert_close(local, expected.reshape(e * u, 11, 11, 6), rtol=0, atol=1e-6)
    planes = torch.stack([*feat.code_channels(state[:, 0], state[:, 1]), (state[:, 2] == 255).float(),
                          state[:, 3].float() / 255], dim=1)
    expected_coarse = feat.block_means_around(planes, rows, cols, 4, 7, torch.tensor((0.0, 1.0, 0.0, 0.0, 0.0)))
    torch.testing.assert_close(coarse, expected_coarse.reshape(e * u, 7, 7, 5), rtol=0, atol=1e-6)


def model_for(observation, **changes):
    network = NetworkConfig(egocentric=SMALL, **changes)
    pheromone = observation.get("pheromone")
    return EgocentricActorCritic(None if pheromone is None else pheromone.shape[-1], 10.0, network)


def scalars_of(env):
    return critic_scalars(env.sim.targets_found, env.sim.step_count, env.config.n_targets, 250)


def test_the_mask_refuses_known_obstacles_and_the_grid_edge_only():
    obstacles = torch.full((4, 5, 5), feat.CODE_FREE, dtype=torch.uint8)
    obstacles[0, 2, 1] = 255                       # a known wall left of (2, 2)
    obstacles[1, 1, 2] = 127                       # unknown above (2, 2): allowed
    rows = torch.tensor([2, 2, 0, 4])
    cols = torch.tensor([2, 2, 0, 4])               # agents 2 and 3 in corners
    mask = feat.action_mask(obstacles, rows, cols)
    assert mask.tolist() == [[False, True, True, True], [True, True, True, True],
                             [False, False, True, True], [True, True, False, False]]


def test_the_mask_comes_from_the_agents_own_map_only():
    observation, env = lived_in_observation()
    model = model_for(observation)
    inputs = model.prepare(observation["grid"], observation["pheromone"], observation["state"], scalars_of(env))
    mask = inputs["mask"]
    assert mask.shape == (6, 2, 4) and not bool(mask.all()), "some agent stands beside a known wall"
    # Everything but agent 0's own M_o may change: its mask stays.
    other = {key: value.clone() for key, value in observation.items()}
    other["grid"][:, 1] = torch.randint_like(other["grid"][:, 1], 0, 256)
    other["grid"][:, 0, 1] = 255 - other["grid"][:, 0, 1]
    other["state"] = torch.randint_like(other["state"], 0, 256)
    changed = model.prepare(other["grid"], other["pheromone"], other["state"], scalars_of(env))["mask"]
    assert torch.equal(changed[:, 0], mask[:, 0])
    # A wall appearing in agent 0's own map beside it is refused at once.
    rows, cols = feat.agent_cells(observation["grid"][:, 0, 2])
    walled = observation["grid"].clone()
    for e in range(6):
        if cols[e] > 0:
            walled[e, 0, 0, rows[e], cols[e] - 1] = 255
    walled_mask = model.prepare(walled, observation["pheromone"])["mask"]
    assert not bool(walled_mask[:, 0, 0].any())


def test_a_masked_move_is_never_sampled_and_has_probability_zero():
    observation, env = lived_in_observation()
    model = model_for(observation)
    inputs = model.prepare(observation["grid"], observation["pheromone"])
    with torch.no_grad():
        logits = model.logits_of(inputs)
    log_probs = torch.log_softmax(logits, dim=-1)
    assert torch.equal(log_probs.exp()[~inputs["mask"]], torch.zeros(int((~inputs["mask"]).sum())))
    generator = torch.Generator().manual_seed(0)
    for _ in range(200):
        actions, logprob = sample_actions(logits, generator)
        assert bool(inputs["mask"].gather(-1, actions.unsqueeze(-1)).all())
        assert bool(torch.isfinite(logprob).all())
    # The entropy counts allowed moves only and stays finite.
    entropy = -(log_probs.exp() * log_probs).sum(-1)
    allowed = inputs["mask"].sum(-1).float()
    assert bool(torch.isfinite(entropy).all()) and bool((entropy <= allowed.log() + 1e-5).all())


def test_an_unmasked_model_leaves_every_move_possible():
    observation, _ = lived_in_observation()
    model = model_for(observation, action_mask=False)
    with torch.no_grad():
        probabilities = torch.softmax(model.logits(observation["grid"], observation["pheromone"]), -1)
    assert bool((probabilities > 0).all())


def test_a_masked_policy_never_collides_in_the_environment():
    observation, env = lived_in_observation(steps=0)
    model = model_for(observation)
    generator = torch.Generator().manual_seed(1)
    for _ in range(60):
        with torch.no_grad():
            actions, _ = sample_actions(model.logits(observation["grid"], observation["pheromone"]), generator)
        observation, *_ = env.step(actions)
        assert not bool(env.sim.quantities()["collided"].any())


def test_the_policy_sees_the_same_views_wherever_the_same_surroundings_are():
    """Translation: a 20x20 world pasted at two places of a 40x40 grid of walls gives identical outputs."""
    observation, _ = lived_in_observation(size=20, batch=2)
    small = observation["grid"]

    def pasted(row, col):
        grid = torch.zeros(2, 2, 3, 40, 40, dtype=torch.uint8)
        grid[:, :, 0] = 255  # all wall: what the 20x20 world's off-grid cells are
        grid[:, :, 1] = 255  # never seen
        grid[:, :, :, row:row + 20, col:col + 20] = small
        return grid

    model = model_for(observation)
    with torch.no_grad():
        here = model.logits(pasted(0, 0), observation["pheromone"])
        there = model.logits(pasted(13, 17), observation["pheromone"])
    torch.testing.assert_close(here, there, rtol=0, atol=0)


@pytest.mark.parametrize("critic_input", ["state", "local"])
def test_an_environment_gets_the_same_outputs_alone_and_in_a_batch(critic_input):
    observation, env = lived_in_observation()
    model = model_for(observation, critic_input=critic_input)
    scalars = scalars_of(env)
    with torch.no_grad():
        logits = model.logits(observation["grid"], observation["pheromone"])
        values = model.value(observation["grid"], observation["pheromone"], observation["state"], scalars)
        for e in range(3):
            alone = {key: value[e:e + 1] for key, value in observation.items()}
            torch.testing.assert_close(model.logits(alone["grid"], alone["pheromone"]), logits[e:e + 1])
            torch.testing.assert_close(model.value(alone["grid"], alone["pheromone"], alone["state"],
                                                   scalars[e:e + 1]), values[e:e + 1])


def test_the_centralised_critic_reads_the_state_and_the_scalars_and_tells_agents_apart():
    observation, env = lived_in_observation()
    model = model_for(observation)
    scalars = scalars_of(env)
    with torch.no_grad():
        value = model.value(observation["grid"], observation["pheromone"], observation["state"], scalars)
        other_state = torch.flip(observation["state"], dims=(-1,))
        assert not torch.equal(value, model.value(observation["grid"], observation["pheromone"], other_state,
                                                  scalars))
        assert not torch.equal(value, model.value(observation["grid"], observation["pheromone"],
                                                  observation["state"], scalars + 0.5))
    assert not torch.equal(value[:, 0], value[:, 1])
    with pytest.raises(ValueError, match="scalars"):
        model.prepare(observation["grid"], observation["pheromone"], observation["state"])


def test_the_ippo_critic_ignores_the_global_state():
    observation, env = lived_in_observation()
    model = model_for(observation, critic_input="local")
    with torch.no_grad():
        value = model.value(observation["grid"], observation["pheromone"], observation["state"])
        other = torch.randint_like(observation["state"], 0, 256)
        assert torch.equal(value, model.value(observation["grid"], observation["pheromone"], other))


def test_the_egocentric_critic_refuses_state_plus_local():
    with pytest.raises(ValueError, match="state\\+local"):
        NetworkConfig(critic_input="state+local").validate()


OTHER_MAP_SIZE = """
import numpy as np
from piloc.config import load_config
from piloc.env.build import make_env
from piloc.maps import generate_rooms
from piloc.sim.config import WorldConfig
from piloc.studies.common import POLICY_DIR
from piloc.train.policy import load_policy

size = {size}
policy = load_policy(POLICY_DIR / "piloc.pt")
assert policy.model.cfg.model == "egocentric"
world = WorldConfig(map_size=size, max_steps=60)
env = make_env(load_config("piloc"), 4, world=world, maps=generate_rooms(4, size=size, seed=size), autoreset=False)
observation = env.reset(seed=5)
found = np.zeros(4)
for _ in range(world.max_steps):
    actions = policy.act(observation, deterministic=False)
    assert actions.shape == (4, 2)
    observation, _, _, _, info = env.step(actions)
    assert not bool(env.sim.quantities()["collided"].any()), "a masked policy never collides"
    found = info["targets_found"].numpy()
assert found.sum() > 0, "the policy finds targets on an unfamiliar map size"
print("ok")
"""


@pytest.mark.parametrize("size", [40, 80])
def test_the_shipped_policy_trained_on_60x60_maps_plays_other_map_sizes(size):
    # In a child process: each map size compiles a set of simulator kernels, and a
    # pytest worker that has compiled many world shapes once crashed inside Taichi's
    # launch (piloc/sim/launch.py); the child keeps these shapes out of the worker.
    import os
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-c", OTHER_MAP_SIZE.format(size=size)], capture_output=True,
                            text=True, timeout=600, env={"TI_SKIP_VERSION_CHECK": "ON", **os.environ})
    assert result.returncode == 0 and "ok" in result.stdout, result.stdout + result.stderr


def test_the_default_model_is_the_lean_network():
    from omegaconf import OmegaConf

    from piloc.config import load_config, train_config, world_config
    from piloc.train.quality import model_label

    config = load_config("piloc")
    network = train_config(config).network
    assert model_label(OmegaConf.structured(network)) == "egocentric-lean"
    world = world_config(config)
    lean = EgocentricActorCritic(world.window, world.pheromone_max, network)
    for net in (lean.actor, lean.critic):
        # 21 -> 11 -> 6 -> 6 cells: the first convolution strides 2, the last one 1.
        assert [conv.stride for conv in net.local.convs] == [(2, 2), (2, 2), (1, 1)]
        assert net.local.flat == 32 * 6 * 6
        assert net.local.fc.out_features == net.coarse.fc.out_features == 128 and net.hidden.out_features == 256
    # Everything the frontier model reads: the frontier channel and the hint, as an input and a logit bias.
    assert lean.frontier and lean.uses_hint and isinstance(lean.actor, HintBiasedNet)
