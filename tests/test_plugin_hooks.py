"""The hook specifications: each is documented, loaded through entry points, and behaves as documented.

Each hook has a test here named ``test_hook_<hook name>_...``;
``test_every_hook_has_a_test`` enforces that.
"""

import inspect
import re
import sys
from pathlib import Path

import pluggy
import pytest
import torch

from piloc.config import load_config
from piloc.contract import hookspecs
from piloc.contract import manager as plugin_manager
from piloc.contract.api import CommStrategy, PluginError, Registration, RewardTerm
from piloc.contract.hookspecs import hookimpl
from piloc.env.build import make_env

DOCS = Path(__file__).resolve().parent.parent / "docs" / "reference" / "hooks.md"
HOOKS = sorted(name for name in dir(hookspecs) if name.startswith("piloc_"))


def signature_line(name: str) -> str:
    function = getattr(hookspecs, name)
    signature = inspect.signature(function)
    params = ", ".join(
        f"{p.name}: {p.annotation}" if p.annotation is not inspect.Parameter.empty else p.name
        for p in signature.parameters.values()
    )
    return f"{name}({params}) -> {signature.return_annotation}"


@pytest.mark.parametrize("name", HOOKS)
def test_every_hook_is_documented_under_its_exact_signature(name):
    headings = re.findall(r"^## (.+)$", DOCS.read_text(), flags=re.M)
    assert signature_line(name) in headings


@pytest.mark.parametrize("name", HOOKS)
def test_every_hook_has_a_test(name):
    tests = [n for n in dir(sys.modules[__name__]) if n.startswith(f"test_hook_{name}_")]
    assert tests, f"no test_hook_{name}_... in {__file__}"


@pytest.mark.parametrize("name", HOOKS)
def test_every_hook_has_a_docstring_saying_what_it_returns(name):
    doc = getattr(hookspecs, name).__doc__
    assert doc and "Returns:" in doc and "Called" in doc


class TemporaryPlugin:
    """Register a plugin object for one test and forget the cached registries after."""

    def __init__(self, plugin, name):
        self.plugin, self.name = plugin, name

    def __enter__(self):
        plugin_manager.plugin_manager().register(self.plugin, name=self.name)
        plugin_manager.registry.cache_clear()
        return self.plugin

    def __exit__(self, *exc):
        plugin_manager.plugin_manager().unregister(name=self.name)
        plugin_manager.registry.cache_clear()


def test_builtins_are_loaded_through_the_piloc_entry_point_group():
    records = {r["plugin"]: r for r in plugin_manager.describe_plugins()}
    for name in ("piloc-comm", "piloc-rewards", "piloc-fallback"):
        assert records[name]["distribution"] == "piloc"


def test_a_misspelled_hook_is_an_error_at_check_pending():
    class Misspelled:
        @hookimpl
        def piloc_comm_strategy(self):  # missing the final "ies"
            return []

    manager = pluggy.PluginManager("piloc")
    manager.add_hookspecs(hookspecs)
    manager.register(Misspelled(), name="misspelled")
    with pytest.raises(pluggy.PluginValidationError, match="piloc_comm_strategy"):
        manager.check_pending()


def test_a_name_registered_twice_is_an_error_naming_both_plugins():
    class Duplicate:
        @hookimpl
        def piloc_comm_strategies(self):
            return [Registration("range", lambda p, c: None)]

    with TemporaryPlugin(Duplicate(), "duplicate"):
        with pytest.raises(PluginError, match="'range' is registered by both"):
            plugin_manager.registry("comm")


class EchoComm(CommStrategy):
    """Links everyone to everyone, remembering each call's step."""

    def __init__(self):
        self.steps = []

    def links(self, positions, step):
        self.steps.append(step.clone())
        b, u = positions.shape[:2]
        return (1 - torch.eye(u, dtype=torch.uint8)).expand(b, u, u).contiguous()


def test_hook_piloc_comm_strategies_a_plugin_strategy_is_built_once_and_called_each_step():
    built = []

    class Plugin:
        @hookimpl
        def piloc_comm_strategies(self):
            def build(params, context):
                built.append(context.batch_size)
                return EchoComm()

            return [Registration("echo", build)]

    with TemporaryPlugin(Plugin(), "echo-plugin"):
        env = make_env(load_config("piloc", ["comm=echo"]), batch_size=3, split="eval")
        env.reset(seed=0)
        for _ in range(4):
            _, _, _, _, info = env.step(torch.zeros((3, 2), dtype=torch.int64))
    assert built == [3]
    assert len(env.comm.steps) == 1 + 4  # the reset's exchange, then one per step
    assert torch.equal(info["messages"], torch.full((3,), 2.0))


def config_with_rewards(tmp_path, rewards_yaml: str):
    """An experiment whose reward is exactly the given ``rewards:`` block."""
    path = tmp_path / "experiment.yaml"
    path.write_text("defaults:\n  - comm: range\n  - fallback: none\nrewards:\n" + rewards_yaml)
    return load_config(str(path))


def test_hook_piloc_reward_terms_a_plugin_term_is_weighted_into_the_reward(tmp_path):
    class Ones(RewardTerm):
        def __call__(self, quantities):
            return torch.ones_like(quantities["reexplore_sum"])

    class Plugin:
        @hookimpl
        def piloc_reward_terms(self):
            return [Registration("ones", lambda p, c: Ones())]

    with TemporaryPlugin(Plugin(), "ones-plugin"):
        config = config_with_rewards(tmp_path, "  only:\n    name: ones\n    weight: 2.5\n")
        env = make_env(config, batch_size=2, split="eval")
        env.reset(seed=0)
        _, reward, _, _, _ = env.step(torch.zeros((2, 2), dtype=torch.int64))
    assert torch.equal(reward, torch.full((2, 2), 2.5))


def test_hook_piloc_fallback_planners_a_plugin_planner_replaces_actions():
    class AlwaysDown:
        def __init__(self):
            self.resets = 0

        def reset(self, mask):
            self.resets += 1

        def override(self, actions):
            return torch.full_like(actions, 3)

        def active(self):
            return torch.ones((2, 2), dtype=torch.bool)

    class Plugin:
        @hookimpl
        def piloc_fallback_planners(self):
            return [Registration("down", lambda p, c: AlwaysDown())]

    with TemporaryPlugin(Plugin(), "down-plugin"):
        env = make_env(load_config("piloc", ["fallback=down"]), batch_size=2, split="eval")
        env.reset(seed=0)
        before = env.sim.positions.clone()
        _, _, _, _, info = env.step(torch.zeros((2, 2), dtype=torch.int64))  # policy says left
    moved = env.sim.positions - before
    assert ((moved[..., 1] == 0) & (moved[..., 0] >= 0)).all()  # down or blocked, never left
    assert info["fallback"].all()
    assert env.planner.resets == 1


def test_hook_piloc_observers_are_told_of_every_episode_end():
    seen = []

    class Observer:
        def on_episode_end(self, episodes):
            seen.append((episodes.env_ids.tolist(), episodes.episode_length.tolist(), episodes.success.tolist()))

    class Plugin:
        @hookimpl
        def piloc_observers(self, context):
            return [Observer()]

    with TemporaryPlugin(Plugin(), "observer-plugin"):
        env = make_env(load_config("piloc", ["world.max_steps=5"]), batch_size=2, split="eval")
        env.reset(seed=0)
        for _ in range(10):
            env.step(torch.zeros((2, 2), dtype=torch.int64))
    ended = [length for _, lengths, _ in seen for length in lengths]
    assert len(seen) >= 2 and all(length <= 5 for length in ended)


def test_a_plugin_that_raises_in_a_hook_is_named():
    class Broken:
        @hookimpl
        def piloc_reward_terms(self):
            raise RuntimeError("boom")

    with TemporaryPlugin(Broken(), "broken-plugin"):
        # The broken plugin is left out of the registry, listed as broken, and every command
        # that builds an environment refuses to run with one line naming it.
        assert "exploration" in plugin_manager.registry("reward")
        assert plugin_manager.broken_plugins()["broken-plugin"] == "raised in piloc_reward_terms: RuntimeError: boom"
        record = next(r for r in plugin_manager.describe_plugins() if r["plugin"] == "broken-plugin")
        assert record["broken"].endswith("boom")
        with pytest.raises(PluginError, match=r"plugin 'broken-plugin' is broken: raised in piloc_reward_terms: "
                                              r"RuntimeError: boom.*piloc plugins"):
            make_env(load_config("piloc"), batch_size=1, split="eval")


def test_a_plugin_that_raises_in_the_step_loop_is_named():
    class Failing(CommStrategy):
        def links(self, positions, step):
            raise RuntimeError("no radio")

    class Plugin:
        @hookimpl
        def piloc_comm_strategies(self):
            return [Registration("failing", lambda p, c: Failing())]

    with TemporaryPlugin(Plugin(), "failing-plugin"):
        with pytest.raises(PluginError, match=r"comm strategy 'failing \(failing-plugin\)' raised in links\(\): no radio"):
            make_env(load_config("piloc", ["comm=failing"]), batch_size=2, split="eval").reset(seed=0)


def test_a_reward_of_the_wrong_shape_fails_on_the_first_step_naming_the_plugin(tmp_path):
    class Broadcasting(RewardTerm):
        def __call__(self, quantities):
            return torch.ones(2)  # [B] instead of [B, U]: would broadcast silently

    class Plugin:
        @hookimpl
        def piloc_reward_terms(self):
            return [Registration("broadcasting", lambda p, c: Broadcasting())]

    with TemporaryPlugin(Plugin(), "shape-plugin"):
        config = config_with_rewards(tmp_path, "  bad:\n    name: broadcasting\n")
        env = make_env(config, batch_size=2, split="eval")
        env.reset(seed=0)
        with pytest.raises(PluginError, match=r"reward term 'bad' from plugin 'shape-plugin': __call__\(\) must return float32 of shape \(2, 2\), finite, "
                                              r"got torch.float32 \(2,\)"):
            env.step(torch.zeros((2, 2), dtype=torch.int64))


def test_links_of_the_wrong_dtype_are_rejected_naming_the_plugin():
    class FloatLinks(CommStrategy):
        def links(self, positions, step):
            b, u = positions.shape[:2]
            return torch.zeros((b, u, u))

    class Plugin:
        @hookimpl
        def piloc_comm_strategies(self):
            return [Registration("float-links", lambda p, c: FloatLinks())]

    with TemporaryPlugin(Plugin(), "dtype-plugin"):
        with pytest.raises(PluginError, match=r"links\(\) must return uint8 of shape \(2, 2, 2\), got torch.float32"):
            make_env(load_config("piloc", ["comm=float-links"]), batch_size=2, split="eval").reset(seed=0)


def test_an_unknown_plugin_name_lists_the_installed_ones():
    with pytest.raises(ValueError, match=r"no comm plugin named 'rnage'. Did you mean 'range'\? Installed: component, .*global.*lossy.*none.*range"):
        make_env(load_config("piloc", ["comm.name=rnage"]), batch_size=1, split="eval")


def test_plugin_parameter_typos_name_the_key_and_suggest_one():
    with pytest.raises(ValueError, match=r"comm.params: unknown key 'drop_probabilty'; did you mean 'drop_probability'\?"):
        make_env(load_config("piloc", ["comm=lossy", "comm.params.drop_probabilty=0.5"]), batch_size=1, split="eval")


def test_hook_piloc_observers_get_the_training_log(tmp_path):
    from piloc.config import train_config, world_config
    from piloc.train.mappo import train

    logged, contexts = [], []

    class Observer:
        def on_training_log(self, step, metrics):
            logged.append((step, metrics["agent_steps"]))

    class Plugin:
        @hookimpl
        def piloc_observers(self, context):
            contexts.append(type(context).__name__)
            return [Observer()]

    with TemporaryPlugin(Plugin(), "training-observer"):
        config = load_config("piloc", ["train=tiny", "train.total_env_steps=256", "train.num_envs=4",
                                       "train.rollout_length=16"])
        train(train_config(config), world_config(config), tmp_path / "run",
              env_factory=lambda world, batch: make_env(config, batch), experiment=config)
    assert "TrainContext" in contexts
    assert [step for step, _ in logged] == list(range(1, len(logged) + 1)) and len(logged) >= 2
    assert logged[-1][1] == 256 * 2
