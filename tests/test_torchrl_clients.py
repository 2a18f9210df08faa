"""TorchRL as a real client: its PettingZoo wrapper over PilocParallelEnv, across episode ends."""

import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from piloc.env.pettingzoo import PilocParallelEnv
from piloc.maps import load_dungeon
from piloc.sim.config import WorldConfig

MAX_STEPS = 20


def wrapped():
    env = PilocParallelEnv(WorldConfig(max_steps=MAX_STEPS), load_dungeon("test").grids[:8])
    return PettingZooWrapper(env=env, use_mask=True, categorical_actions=True, seed=0)


def test_the_wrapper_checks_its_specs_and_rolls_out_across_episode_ends():
    env = wrapped()
    check_env_specs(env)
    rollout = env.rollout(3 * MAX_STEPS + 5, break_when_any_done=False)
    group = rollout["agent"]
    assert group["observation", "grid"].shape == (3 * MAX_STEPS + 5, 2, 3, 60, 60)
    done = rollout["next", "done"].squeeze(-1)
    assert done.sum() == 3, "three episodes ended and the wrapper reset after each"
    lengths = rollout["next", "agent", "info", "episode_length"][done]
    assert torch.all(lengths == MAX_STEPS)
    # TorchRL picks up "action_mask" by name: its random actions keep to the allowed moves.
    chosen = group["action_mask"].gather(-1, group["action"].unsqueeze(-1)).squeeze(-1)
    assert chosen.all()
    assert not group["action_mask"].all(), "the mask refused some moves along the walls"


def test_the_torchrl_how_to_runs_as_written(capsys):
    from test_tutorials import DOCS, blocks

    page = DOCS / "how-to" / "torchrl.md"
    namespace = {"__name__": "__how_to__"}
    ran = 0
    for index, (language, _, body) in enumerate(blocks(page)):
        if language == "python":
            exec(compile(body, f"{page.name} block {index}", "exec"), namespace)
            ran += 1
    assert ran == 3
    out = capsys.readouterr().out
    assert "3 episodes ended, after [40, 40, 40] steps" in out
    assert "every random action was an allowed move: True" in out
    assert "torch.Size([3, 4, 60, 60]) torch.uint8" in out
