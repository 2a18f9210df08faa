"""Every shipped config loads, builds and runs; bad configs fail naming the key."""


import pytest
import torch
from omegaconf import OmegaConf

from piloc.cli import main
from piloc.config import (
    CONFIG_ROOT,
    GROUPS,
    ConfigError,
    experiment_names,
    group_choices,
    load_config,
    resolve_plugins,
)
from piloc.env.build import make_env

PAPER_VARIANTS = ["piloc", "piloc-ph", "piloc-com", "piloc-com-ph"]


def test_the_four_paper_variants_ship():
    assert set(PAPER_VARIANTS) <= set(experiment_names())


@pytest.mark.parametrize("name", sorted(p.stem for p in (CONFIG_ROOT / "experiment").glob("*.yaml")))
def test_every_experiment_config_builds_an_env_that_steps(name):
    env = make_env(load_config(name), batch_size=2, split="eval")
    env.reset(seed=0)
    _, reward, _, _, _ = env.step(torch.zeros((2, env.n_agents), dtype=torch.int64))
    assert reward.shape == (2, env.n_agents)


@pytest.mark.parametrize(
    "group,choice",
    [(group, choice) for group in GROUPS for choice in group_choices(group)],
)
def test_every_group_file_loads_as_an_override(group, choice):
    config = load_config("piloc", [f"{group}={choice}"])
    assert config is not None


def test_every_config_key_has_a_comment_line_above_it():
    for path in CONFIG_ROOT.rglob("*.yaml"):
        lines = path.read_text().splitlines()
        for number, line in enumerate(lines):
            stripped = line.strip()
            is_key = stripped and not stripped.startswith(("#", "-")) and stripped.endswith(":") is False and ":" in stripped
            if is_key and number > 0:
                before = lines[number - 1].strip()
                assert before.startswith("#") or before.endswith(":") or before.startswith("-"), (
                    f"{path.relative_to(CONFIG_ROOT)} line {number + 1} ({stripped!r}) has no comment above it"
                )


@pytest.mark.parametrize("variant,comm,has_pheromone_reward,shows_pheromone", [
    ("piloc", "range", True, True),
    ("piloc-ph", "range", False, False),
    ("piloc-com", "none", True, True),
    ("piloc-com-ph", "none", False, False),
])
def test_the_paper_variants_switch_the_right_mechanisms(variant, comm, has_pheromone_reward, shows_pheromone):
    config = load_config(variant)
    assert config.comm.name == comm
    assert ("pheromone" in config.rewards) == has_pheromone_reward
    assert config.world.pheromone_observation == shows_pheromone


def test_a_misspelled_override_names_the_key_and_suggests_the_right_one():
    with pytest.raises(ConfigError, match=r"unknown key 'world.n_agnets'; did you mean 'n_agents'\?"):
        load_config("piloc", ["world.n_agnets=3"])


def test_a_wrong_type_names_the_key():
    with pytest.raises(ConfigError, match=r"key 'world.n_agents': Value 'three'"):
        load_config("piloc", ["world.n_agents=three"])


def test_an_out_of_range_value_names_the_key_and_range():
    with pytest.raises(ConfigError, match=r"world.view_radius=0.0 is out of range"):
        load_config("piloc", ["world.view_radius=0"])


def test_a_typo_in_a_yaml_file_names_the_file_and_the_key(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("world:\n  comm_rnage: 4\n")
    with pytest.raises(ConfigError, match=rf"{path}: unknown key 'world.comm_rnage'; did you mean 'comm_range'\?"):
        load_config(str(path))


def test_an_unknown_group_choice_suggests_the_nearest_and_lists_the_available_ones():
    with pytest.raises(ConfigError, match=r"no rewards config named 'papr'; did you mean 'paper'\? "
                                          r"Available: paper, paper-no-pheromone"):
        load_config("piloc", ["rewards=papr"])


def test_an_unknown_plugin_choice_names_the_installed_plugins_and_suggests_the_nearest():
    with pytest.raises(ConfigError, match=r"comm=rnage: no installed comm plugin .*did you mean 'range'\?.*"
                                          r"Installed comm plugins: component, .*range"):
        load_config("piloc", ["comm=rnage"])
    with pytest.raises(ConfigError, match=r"fallback=hybird: .*did you mean 'hybrid'"):
        load_config("piloc", ["fallback=hybird"])


def test_an_unknown_experiment_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match=r"not one of .*piloc-com"):
        load_config("picol")


def test_overrides_apply_after_the_files():
    config = load_config("piloc-com", ["comm=global", "world.n_agents=4", "rewards.collision.params.penalty=1.5"])
    assert config.comm.name == "global"
    assert config.world.n_agents == 4
    assert config.rewards.collision.params.penalty == 1.5


def test_a_group_choice_applies_over_a_file_that_spells_the_section_out(tmp_path):
    # A run's config.yaml has no defaults list: every section is written out, and a
    # choice on the command line must still win over it, whole.
    saved = tmp_path / "config.yaml"
    OmegaConf.save(resolve_plugins(load_config("piloc", ["comm=range", "comm.params.comm_range=5"])), saved)
    config = load_config(str(saved), ["comm=global", "model=paper", "fallback=hybrid",
                                      "rewards=paper-no-pheromone", "train=tiny"])
    assert config.comm.name == "global" and dict(config.comm.params) == {}
    assert config.train.network == load_config("piloc", ["model=paper"]).train.network
    assert config.fallback.name == "hybrid"
    assert "pheromone" not in config.rewards and "pheromone" in load_config(str(saved)).rewards
    # A preset changes its keys only: the run's network stays.
    assert config.train.total_env_steps == 2048
    assert load_config(str(saved), ["train=tiny"]).train.network == load_config("piloc").train.network
    # Where the file's defaults list names the group, its own keys still apply over the choice.
    assert load_config("ippo", ["model=paper"]).train.network.critic_input == "local"


def test_config_show_prints_the_resolved_config(capsys):
    assert main(["config", "show", "piloc-ph", "world.n_agents=3"]) == 0
    out = capsys.readouterr().out
    assert "n_agents: 3" in out and "pheromone_observation: false" in out and "name: range" in out


def test_config_show_reports_errors_in_one_line(capsys):
    assert main(["config", "show", "piloc", "world.n_agnets=3"]) == 2
    assert "did you mean 'n_agents'" in capsys.readouterr().err


def test_plugins_command_lists_builtins_with_distribution_version_and_hooks(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "piloc-comm  (piloc 0.1.0)" in out
    assert "hooks: piloc_comm_strategies" in out
    assert "comm: component, global, lossy, none, range" in out
    assert "gossip  (piloc-gossip 0.1.0)" in out
