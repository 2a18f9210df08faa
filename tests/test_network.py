"""The network's fast paths compute the layers they stand for: patch matmuls are convs, mixes are FCs."""

import pytest
import torch
import torch.nn.functional as F

from piloc.train.config import NetworkConfig, PaperModelConfig
from piloc.train.network import ActorCritic, MapEncoder, cut_patches, window_patches


def paper_network(critic_input="state", **widths) -> NetworkConfig:
    """The paper's network as the paper has it: no action mask, a maps-only critic."""
    return NetworkConfig(model="paper", action_mask=False, critic_scalars=False, critic_input=critic_input,
                         paper=PaperModelConfig(**widths))


@pytest.mark.parametrize("patch, size", [(4, 60), (4, 13), (2, 12), (1, 11)])
def test_cut_patches_times_the_weights_is_the_convolution(patch, size):
    generator = torch.Generator().manual_seed(patch * 100 + size)
    maps = torch.randint(0, 256, (3, 2, 3, size, size), dtype=torch.uint8, generator=generator)
    kernel = 3 if patch == 1 else patch
    conv = torch.nn.Conv2d(3, 5, kernel, stride=1 if patch == 1 else patch, padding=1 if patch == 1 else 0)
    expected = conv(maps.reshape(6, 3, size, size).float())                        # [6, 5, s, s]
    patches = cut_patches(maps, patch)
    side = expected.shape[-1]
    assert patches.shape == (3, 2, side * side, 3 * kernel * kernel) and patches.dtype == torch.float32
    got = F.linear(patches, conv.weight.reshape(5, -1), conv.bias)                 # [3, 2, Q, 5]
    got = got.reshape(6, side, side, 5).permute(0, 3, 1, 2)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-3)


def test_window_patches_are_3x3_padded_patches():
    window = torch.rand(4, 2, 11, 11)
    patches = window_patches(window)
    assert patches.shape == (4, 2, 121, 9)
    padded = F.pad(window, (1, 1, 1, 1))
    # Cell (row 5, col 0): its 3x3 neighbourhood, with the zero padding on the left.
    torch.testing.assert_close(patches[1, 0, 5 * 11 + 0], padded[1, 0, 5:8, 0:3].reshape(9))


def reference_encoder(encoder: MapEncoder, maps: torch.Tensor, patch: int):
    """The encoder written with plain NCHW convs on the map, pooling and FC layers."""
    channels = maps.shape[1]
    convs = list(encoder.convs)
    if patch == 1:  # a 3x3 conv, its weights in a Linear
        weight = encoder.first.weight.reshape(-1, channels, 3, 3)
        bias, stride, padding = encoder.first.bias, 1, 1
    else:  # a 3x3 conv over the patch grid is a (3*patch)-wide conv with stride patch on the map
        head = convs.pop(0)
        out = head.weight.shape[0]
        # s2d channel (c, i, j) at grid offset (di, dj) is map cell (di*patch + i, dj*patch + j) of channel c.
        weight = head.weight.reshape(out, channels, patch, patch, 3, 3).permute(0, 1, 4, 2, 5, 3)
        weight = weight.reshape(out, channels, 3 * patch, 3 * patch)
        bias, stride, padding = head.bias, patch, patch
        side = maps.shape[-1] // patch * patch
        maps = maps[..., :side, :side]  # cells past the last whole patch are not read
    x = F.conv2d(maps.float() * encoder.input_scale, weight, bias, stride=stride, padding=padding)
    for layer in convs:
        x = layer(F.relu(x))
    x = F.relu(F.max_pool2d(x, 2, ceil_mode=True))                                 # [K, C, p, p]
    x = x.flatten(2)                                                               # [K, C, P]
    x = F.relu(encoder.mix_channels(x.transpose(1, 2)))                            # [K, P, C']
    x = F.relu(encoder.mix_positions(x.transpose(1, 2)))                           # [K, C', P']
    return x.flatten(1)


@pytest.mark.parametrize("patch, size, channels", [(4, 60, (6,)), (4, 14, (6,)), (4, 60, (6, 10)), (2, 12, (5, 4, 6)),
                                                   (1, 11, (6, 10)), (1, 11, (6,))])
def test_the_map_encoder_matches_plain_convolutions_forward_and_backward(patch, size, channels):
    torch.manual_seed(0)
    encoder = MapEncoder(2, size, patch, channels, 7, 5)
    maps = torch.randint(0, 256, (4, 2, size, size), dtype=torch.uint8)
    fast = encoder(cut_patches(maps, patch))
    fast.square().sum().backward()
    fast_grads = [p.grad.clone() for p in encoder.parameters()]
    encoder.zero_grad()
    slow = reference_encoder(encoder, maps, patch)
    slow.square().sum().backward()
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-5)
    for got, expected in zip(fast_grads, (p.grad for p in encoder.parameters())):
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4)


def _observation(batch=4, agents=2, size=20):
    generator = torch.Generator().manual_seed(1)
    grid = torch.randint(0, 200, (batch, agents, 3, size, size), dtype=torch.uint8, generator=generator)
    for e in range(batch):
        for u in range(agents):
            cell = (3 * e + 5 * u) % (size * size)
            grid[e, u, 2].view(-1)[cell] = 255  # the agent's own cell in its trail
    return {"grid": grid,
            "pheromone": 10 * torch.rand(batch, agents, 11, 11, generator=generator),
            "state": torch.randint(0, 256, (batch, 4, size, size), dtype=torch.uint8, generator=generator)}


@pytest.mark.parametrize("critic_input", ["state", "local", "state+local"])
def test_an_environment_gets_the_same_outputs_alone_and_in_a_batch(critic_input):
    observation = _observation()
    model = ActorCritic.for_observation(observation, 10.0, paper_network(critic_input, patch=2))
    with torch.no_grad():
        logits = model.logits(observation["grid"], observation["pheromone"])
        values = model.value(observation["grid"], observation["pheromone"], observation["state"])
        for e in range(observation["grid"].shape[0]):
            alone = {key: value[e:e + 1] for key, value in observation.items()}
            torch.testing.assert_close(model.logits(alone["grid"], alone["pheromone"]), logits[e:e + 1])
            torch.testing.assert_close(model.value(alone["grid"], alone["pheromone"], alone["state"]),
                                       values[e:e + 1])


def test_prepared_inputs_give_the_same_outputs_as_observations():
    observation = _observation()
    model = ActorCritic.for_observation(observation, 10.0, paper_network(patch=2))
    inputs = model.prepare(observation["grid"], observation["pheromone"], observation["state"])
    assert set(inputs) == {"maps", "pheromone", "state", "cell", "mask"}
    assert all(value.shape[0] == 4 for value in inputs.values())
    with torch.no_grad():
        assert torch.equal(model.logits_of(inputs), model.logits(observation["grid"], observation["pheromone"]))
        assert torch.equal(model.value_of(inputs),
                           model.value(observation["grid"], observation["pheromone"], observation["state"]))


def test_each_map_encoder_reads_its_own_map_and_the_trail():
    observation = _observation()
    model = ActorCritic.for_observation(observation, 10.0, paper_network(patch=2))
    encoder = model.actor.encoder
    grid = observation["grid"]

    def features(changed_channel):
        other = grid.clone()
        if changed_channel is not None:
            other[:, :, changed_channel] = 255 - other[:, :, changed_channel]
        maps = model.prepare(other)["maps"].flatten(0, 1)
        width = encoder.channel_width
        return encoder.obstacles(maps[..., :2 * width]), encoder.exploration(maps[..., width:])

    with torch.no_grad():
        obstacles, exploration = features(None)
        for channel, (reads_obstacles, reads_exploration) in {0: (True, False), 1: (False, True),
                                                              2: (True, True)}.items():
            o, e = features(channel)
            assert (not torch.equal(o, obstacles)) == reads_obstacles, channel
            assert (not torch.equal(e, exploration)) == reads_exploration, channel
