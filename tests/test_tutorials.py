"""Every tutorial runs as written, and the documentation site builds offline in strict mode.

A tutorial page (``docs/tutorials/NN-*.md``) is run top to bottom in a fresh
temporary folder, the way a reader works through it:

* a fenced block with ``title="PATH"`` is a file the reader creates: it is
  written to ``PATH`` exactly as the page shows it (pages hold their code
  inline, so the page source on a code host shows it too);
* a ``python`` block runs, all of a page's blocks in one namespace, in order;
* a ``bash`` block runs line by line: ``piloc ...`` through
  ``piloc.cli.main`` in this process (the exit status must be 0), ``pytest
  ...`` in a subprocess, ``pip install -e FOLDER`` as :class:`Installs`
  describes; the lines in ``SKIPPED`` are not run, for the reason given
  there; any other command fails the test, so a tutorial cannot quietly
  grow a step this file does not run;
* other blocks (``text``: what the reader should see) are only shown.

So a tutorial that stops working fails here. The budgets in the tutorials
are tiny on purpose (a few scenarios, ``train=tiny``), and every page uses
the default world shape, so the Taichi kernels are compiled once.
"""

from __future__ import annotations

import importlib
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from piloc.cli import main
from piloc.contract import manager as plugin_manager

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("[0-9][0-9]-*.md"))

FENCE = re.compile(r"^```(?P<lang>[\w-]*)(?P<attrs>[^\n]*)\n(?P<body>.*?)^```[ \t]*$", re.M | re.S)
TITLE = re.compile(r'title="(?P<path>[^"]+)"')

# Lines a reader runs that this test does not (by how they start), and why.
SKIPPED = {
    "bash run.sh": "creates a virtual environment and installs into it (this test already runs in one; "
                   "`run.sh test` would also start the whole suite again)",
    "source .venv/bin/activate": "activates the environment run.sh made (this test already runs in one)",
    "tensorboard": "starts a server that runs until stopped (tutorial 5 reads the same logs in Python)",
}

# What each tutorial leaves behind for the reader to look at, checked after it ran.
SHOULD_SEE = {
    "01-quickstart.md": ["results/first/results.md", "results/first/comparison.png", "episode.gif"],
    "02-ablations.md": ["results/ablation/results.md", "results/ablation/ablation.png", "results/ablation/paired.md",
                        "results/lossy/results.json"],
    "03-comm-plugin.md": ["piloc-periodic/pyproject.toml", "results/periodic-5/results.json", "comm-comparison.png"],
    "04-reward-and-planner.md": ["spread-out.yaml", "results/random-guard/results.json"],
    "05-training.md": ["runs/first/policy.pt", "runs/killed/policy.pt", "results/trained/results.json"],
    "06-pettingzoo.md": ["pettingzoo-episode.gif"],
}


def blocks(page: Path) -> list[tuple[str, str, str]]:
    """``(language, attributes, body)`` of every fenced block of a page, in order."""
    text = page.read_text()
    found = [(m["lang"], m["attrs"], m["body"]) for m in FENCE.finditer(text)]
    # A fence this pattern misses (indented, say) would silently not run: refuse it.
    fences = len(re.findall(r"^[ \t]*```", text, flags=re.M))
    assert fences == 2 * len(found), f"{page.name}: a code fence is indented or unclosed; keep fences at column 0"
    return found


def commands(body: str) -> list[str]:
    """The command lines of a bash block, continuation lines joined, comments and blank lines dropped."""
    joined = re.sub(r"\\\n\s*", " ", body)
    return [line.strip() for line in joined.splitlines() if line.strip() and not line.strip().startswith("#")]


class Installs:
    """What ``pip install -e FOLDER`` does for a plugin distribution, done in this process.

    pip itself would change the environment the whole test suite runs in,
    and needs the network to build. Installing a distribution amounts to
    its package folder on ``sys.path`` and a ``.dist-info`` with its entry
    points, which is what ``importlib.metadata`` (and so pluggy) reads; this
    writes exactly that into a temporary site folder and reloads the plugins.
    """

    def __init__(self, site: Path):
        self.site = site
        self.paths: list[str] = []
        self.packages: list[str] = []

    def install(self, folder: Path) -> None:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib

        project = tomllib.loads((folder / "pyproject.toml").read_text())
        name, version = project["project"]["name"], project["project"]["version"]
        entry_points = project["project"].get("entry-points", {})
        info = self.site / f"{name.replace('-', '_')}-{version}.dist-info"
        info.mkdir(parents=True, exist_ok=True)
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
        (info / "entry_points.txt").write_text("".join(
            f"[{group}]\n" + "".join(f"{key} = {value}\n" for key, value in points.items())
            for group, points in entry_points.items()))
        self.packages += project.get("tool", {}).get("setuptools", {}).get("packages", [])
        for path in (str(folder.resolve()), str(self.site)):
            if path not in sys.path:
                sys.path.insert(0, path)
                self.paths.append(path)
        importlib.invalidate_caches()
        self.reload_plugins()

    def pythonpath(self) -> str:
        return os.pathsep.join(self.paths + [os.environ.get("PYTHONPATH", "")])

    @staticmethod
    def reload_plugins() -> None:
        plugin_manager.plugin_manager.cache_clear()
        plugin_manager.registry.cache_clear()

    def uninstall(self) -> None:
        for path in self.paths:
            sys.path.remove(path)
        for module in list(sys.modules):
            if module.split(".")[0] in self.packages:
                del sys.modules[module]
        importlib.invalidate_caches()
        if self.paths:
            self.reload_plugins()


def run_commands(body: str, installs: Installs, page: str) -> None:
    for line in commands(body):
        words = shlex.split(line, comments=True)
        skipped = next((why for start, why in SKIPPED.items() if line.startswith(start)), None)
        if skipped:
            print(f"$ {line}    [not run: {skipped}]")
        elif words[:3] == ["pip", "install", "-e"] and len(words) == 4:
            print(f"$ {line}    [installed in this process: see Installs]")
            installs.install(Path(words[3]))
        elif words[0] == "piloc":
            print(f"$ {line}")
            sys.argv = words  # results.md records the command from sys.argv
            status = main(words[1:])
            assert status == 0, f"{page}: `{line}` exited with {status} (its error is in the captured stderr)"
        elif words[0] == "pytest":
            # In a subprocess: a test session inside this one would share its plugins and modules.
            print(f"$ {line}")
            env = dict(os.environ, PYTHONPATH=installs.pythonpath())
            result = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *words[1:]],
                                    capture_output=True, text=True, env=env)
            print(result.stdout[-2000:])
            assert result.returncode == 0, f"{page}: `{line}` failed\n{result.stdout}\n{result.stderr}"
        else:
            pytest.fail(f"{page}: `{line}` is a command this test cannot run; use piloc, pytest, "
                        "pip install -e, or a python block")


@pytest.fixture
def reader(tmp_path, monkeypatch):
    """A fresh working folder, and everything a tutorial changes put back afterwards."""
    workdir = tmp_path / "work"
    workdir.mkdir()
    monkeypatch.chdir(workdir)
    monkeypatch.setattr(sys, "argv", ["piloc"])
    installs = Installs(tmp_path / "site")
    threads = torch.get_num_threads()
    # One torch thread, as the experiment workers use (piloc.studies.grid): the tutorials' batches
    # are tiny, and on a shared machine a second thread only contends with other work.
    torch.set_num_threads(1)
    yield workdir, installs
    installs.uninstall()
    torch.set_num_threads(threads)


def test_there_are_six_numbered_tutorials():
    assert [page.name[:2] for page in TUTORIALS] == ["01", "02", "03", "04", "05", "06"]
    assert set(SHOULD_SEE) == {page.name for page in TUTORIALS}


@pytest.mark.parametrize("page", TUTORIALS, ids=[page.stem for page in TUTORIALS])
def test_the_tutorial_runs_as_written(page, reader):
    workdir, installs = reader
    namespace = {"__name__": "__tutorial__"}
    started = time.perf_counter()
    ran = 0
    for index, (language, attrs, body) in enumerate(blocks(page)):
        title = TITLE.search(attrs)
        if title:
            path = workdir / title["path"]
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)
        elif language == "python":
            exec(compile(body, f"{page.relative_to(ROOT)} block {index}", "exec"), namespace)
            ran += 1
        elif language == "bash":
            run_commands(body, installs, page.name)
            ran += 1
    assert ran, f"{page.name} has no python or bash block to run"
    missing = [path for path in SHOULD_SEE[page.name] if not (workdir / path).exists()]
    assert not missing, f"{page.name} ran but did not produce {missing}"
    print(f"{page.name}: {time.perf_counter() - started:.1f} s")


def test_the_site_builds_offline_in_strict_mode(tmp_path):
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, NO_MKDOCS_2_WARNING="1"),
    )
    assert result.returncode == 0, result.stderr
    for page in site.rglob("*.html"):
        html = page.read_text()
        # A fence Markdown did not recognise shows up as literal backticks.
        assert "```" not in html, f"{page.relative_to(site)} shows a code fence as text"
        # Nothing the pages load comes from the network (fonts, scripts, styles).
        remote = re.findall(r'<(?:link|script|img)[^>]+(?:href|src)="(https?:)?//[^"]*"', html)
        assert not remote, f"{page.relative_to(site)} loads {remote[0]} from the network"
    for tutorial in TUTORIALS:
        assert (site / "tutorials" / f"{tutorial.stem}.html").exists()
    assert (site / "reference" / "api" / "env.html").exists()


@pytest.mark.parametrize("page", TUTORIALS, ids=lambda page: page.name)
def test_a_tutorial_shows_its_code_inline(page):
    text = page.read_text()
    assert "--8<--" not in text, f"{page.name} includes a file: put its code on the page"
