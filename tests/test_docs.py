"""The code in the docs runs as written."""

import re
import types
from pathlib import Path

import pytest
import torch

from piloc.config import load_config
from piloc.contract import manager as plugin_manager
from piloc.env.build import make_env

DOCS = Path(__file__).resolve().parent.parent / "docs"


def python_blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(), flags=re.S)


def yaml_blocks(page: str) -> list[str]:
    return re.findall(r"```yaml\n(.*?)```", (DOCS / page).read_text(), flags=re.S)


@pytest.fixture
def plugin_modules_from_the_how_to():
    """The how-to's three plugin examples, each run as a module and registered as a plugin."""
    blocks = python_blocks("how-to/plugins.md")
    names = []
    for index, source in enumerate(blocks[:3]):
        module = types.ModuleType(f"how_to_plugin_{index}")
        exec(compile(source, f"docs/how-to/plugins.md block {index}", "exec"), module.__dict__)
        plugin_manager.plugin_manager().register(module, name=module.__name__)
        names.append(module.__name__)
    plugin_manager.registry.cache_clear()
    yield blocks
    for name in names:
        plugin_manager.plugin_manager().unregister(name=name)
    plugin_manager.registry.cache_clear()


def test_the_plugin_how_to_examples_register_and_run(plugin_modules_from_the_how_to, tmp_path):
    blocks = plugin_modules_from_the_how_to
    assert "nearest" in plugin_manager.registry("comm")
    assert "stay_penalty" in plugin_manager.registry("reward")
    assert "back-off" in plugin_manager.registry("fallback")

    # The reward snippet, as an experiment's rewards block.
    rewards_yaml = yaml_blocks("how-to/plugins.md")[0]
    path = tmp_path / "experiment.yaml"
    path.write_text("defaults:\n  - comm: nearest\n  - fallback: back-off\n" + rewards_yaml)
    env = make_env(load_config(str(path), ["world.n_agents=3"]), batch_size=4, split="eval")
    env.reset(seed=0)
    for _ in range(10):
        _, reward, _, _, info = env.step(torch.randint(0, 4, (4, 3)))
        assert reward.shape == (4, 3) and (reward <= 0).all()
        assert (env.comm.links(env.sim.positions, env.sim.step_count).sum(dim=2) <= 1).all()

    # The "Testing it" block, run as the test it is.
    namespace = {}
    exec(compile(blocks[3], "docs/how-to/plugins.md testing block", "exec"), namespace)
    namespace["test_nearest_links_at_most_one_agent"]()


def test_the_environment_page_examples_run():
    blocks = python_blocks("explanation/environment.md")
    namespace = {}
    for index, source in enumerate(blocks):
        source = source.replace('load_movingai("arena.map", size=60)', "None")  # no such file here
        exec(compile(source, f"docs/explanation/environment.md block {index}", "exec"), namespace)
    assert namespace["obs"]["grid"].shape == (64, 2, 3, 60, 60)


def test_the_readme_python_example_runs():
    source = re.findall(r"```python\n(.*?)```", (DOCS.parent / "README.md").read_text(), flags=re.S)[0]
    namespace = {}
    exec(compile(source, "README.md", "exec"), namespace)
    assert namespace["reward"].shape == (256, 3)


def test_the_config_how_to_commands_resolve(tmp_path, capsys):
    from piloc.cli import main

    variant = yaml_blocks("how-to/configs.md")[1]
    path = tmp_path / "piloc-component.yaml"
    path.write_text(variant)
    assert main(["config", "show", str(path)]) == 0
    assert "name: component" in capsys.readouterr().out


def bash_commands(page: str) -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", (DOCS / page).read_text(), flags=re.S)
    return [line.strip() for block in blocks for line in block.splitlines()
            if line.strip() and not line.strip().startswith("#")]


def test_the_third_party_plugin_how_to_runs_as_written(tmp_path, monkeypatch, capsys):
    import shlex

    from piloc.cli import main

    monkeypatch.chdir(tmp_path)
    commands = bash_commands("how-to/third-party-plugins.md")
    assert len(commands) == 7
    for line in commands:
        if line.startswith("pip install -e examples/piloc-gossip"):
            # run.sh installed it into this environment already.
            assert "gossip" in plugin_manager.registry("comm")
            continue
        assert line.startswith("piloc "), line
        assert main(shlex.split(line)[1:]) == 0, line
    out = capsys.readouterr().out
    assert "gossip: push gossip" in out, "piloc plugins shows each mechanism's description"
    assert "comm_range: 6.0" in out and "distribution: piloc-gossip" in out
    assert (tmp_path / "results" / "gossip-sweep" / "results.md").read_text().count("`comm=gossip`") == 1


def test_a_plugin_a_config_needs_but_is_not_installed_is_named_with_its_recorded_source():
    from piloc.validation import ConfigError

    config = load_config("piloc")
    config.comm.name = "vanished"
    config.plugins = {"comm": {"name": "vanished", "plugin": "vanished", "distribution": "piloc-vanished",
                               "version": "2.0"}}
    with pytest.raises(ConfigError, match=r"comm: comm plugin 'vanished' is not installed.*"
                                          r"from piloc-vanished 2.0 .*install that distribution"):
        make_env(config, batch_size=1, split="eval")


# ============================================================ the front page
def test_the_front_page_shows_the_figures_docs_figures_made():
    from PIL import Image

    from piloc.studies.comparison import OMNISCIENT
    from piloc.studies.front_page import ASSETS

    index = (DOCS / "index.md").read_text()
    assets = DOCS / "assets"
    for name in ASSETS:
        assert (assets / name).is_file(), f"docs/assets/{name}: run piloc docs-figures"
    assert "](assets/episode.gif)" in index and "](assets/comparison.png)" in index
    assert '--8<-- "headline-table.md"' in index
    table = (assets / "headline-table.md").read_text()
    assert table.startswith("Made by `piloc docs-figures")
    for row in ("| PILOC |", "| PILOC + hybrid |", "| MASAC |", "| QMIX |", "| Frontier |", f"| {OMNISCIENT} |"):
        assert row in table, row
    with Image.open(assets / "episode.gif") as gif:
        assert gif.n_frames > 10 and gif.size[0] > 600
    evaluate = (DOCS / "how-to" / "evaluate.md").read_text()
    for name in ("ablation.png", "scalability.png", "training-curve.png"):
        assert f"](../assets/{name})" in evaluate, name


def test_docs_figures_writes_every_file(tmp_path):
    from piloc.studies.front_page import ASSETS, write_front_page

    # One pool worker: the 3-, 4- and 5-agent jobs then compile each team size's kernels once and the
    # next job reads them from the kernel cache; two workers compiled each twice at the same time
    # (about 50 s each for 5 agents on a cold cache, as in CI).
    written = write_front_page(tmp_path, scenarios=2, workers=1, log=None)
    assert [path.name for path in written] == list(ASSETS)
    table = (tmp_path / "headline-table.md").read_text()
    assert "--scenarios 2" in table and table.count("\n|") >= 10
    assert table.splitlines()[2] == "| method | SR | paper SR | AS | paper AS | trained for |"


def markdown_tables_without_a_header_row(text: str) -> list[str]:
    """The first line of every table in ``text`` not followed by a ``|---|`` row (outside code blocks)."""
    lines, in_code, bad = text.split("\n"), False, []
    for i, line in enumerate(lines):
        if line.startswith("```"):
            in_code = not in_code
        starts_table = line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|"))
        if not in_code and starts_table:
            following = lines[i + 1] if i + 1 < len(lines) else ""
            if not re.match(r"^\|\s*:?-", following):
                bad.append(line)
    return bad


def test_the_table_check_finds_a_table_without_its_separator_row():
    assert markdown_tables_without_a_header_row("| a | b |\n|---|---|\n| 1 | 2 |\n") == []
    assert markdown_tables_without_a_header_row("text\n\n| a | b |\n| 1 | 2 |\n") == ["| a | b |"]
    assert markdown_tables_without_a_header_row("```\n| a | b |\n```\n") == []


def test_every_markdown_table_in_the_docs_renders_as_a_table():
    """A table whose header is not followed by a |---| row renders as one paragraph of pipes."""
    root = DOCS.parent
    pages = [*DOCS.rglob("*.md"), root / "README.md", root / "piloc" / "policies" / "README.md"]
    bad = {str(page.relative_to(root)): rows for page in pages
           if (rows := markdown_tables_without_a_header_row(page.read_text(encoding="utf-8")))}
    assert not bad, f"tables without a |---| row under their header: {bad}"
