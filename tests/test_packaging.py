"""The package list in pyproject.toml covers every package, and the data ships."""

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def test_every_piloc_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(path.parent.relative_to(ROOT).parts)
        for path in (ROOT / "piloc").rglob("__init__.py")
        if "__pycache__" not in path.parts
    }
    assert found - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"


def test_builtin_plugins_and_configs_install_under_real_names():
    import piloc_configs
    import piloc_plugins

    assert Path(piloc_plugins.__file__).parent == ROOT / "plugins"
    assert Path(piloc_configs.__file__).parent == ROOT / "configs"


def test_the_dungeon_archive_ships_with_its_licence():
    data = ROOT / "piloc" / "maps" / "data"
    assert (data / "dungeon-maps.npz").stat().st_size < 2_000_000
    assert "Robust Field Autonomy Lab" in (data / "LICENSE-dungeon-maps.txt").read_text()


def _module_level_imports(path: Path) -> set[str]:
    """piloc modules a file imports at module level (imports inside functions run later, on use)."""
    import ast

    tree = ast.parse(path.read_text())
    found = set()
    for node in tree.body:
        if isinstance(node, ast.If):  # "if TYPE_CHECKING:" blocks do not run
            continue
        for item in ast.walk(node) if isinstance(node, (ast.Import, ast.ImportFrom)) else ():
            if isinstance(item, ast.ImportFrom) and item.module and item.module.startswith("piloc"):
                found.add(item.module)
                found.update(f"{item.module}.{alias.name}" for alias in item.names)
            elif isinstance(item, ast.Import):
                found.update(alias.name for alias in item.names if alias.name.startswith("piloc"))
    return found


def test_piloc_modules_import_each_other_without_circles():
    modules = {}
    for path in (ROOT / "piloc").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path
    graph = {name: {m for m in _module_level_imports(path) if m in modules and m != name}
             for name, path in modules.items()}
    # A package's own __init__ importing its submodules is how packages re-export; not a circle.
    for name in graph:
        graph[name] = {m for m in graph[name] if not (m.startswith(name + ".") and modules[name].name == "__init__.py")}
    state, stack = {}, []

    def visit(name):
        state[name] = "open"
        stack.append(name)
        for dependency in sorted(graph[name]):
            if state.get(dependency) == "open":
                cycle = stack[stack.index(dependency):] + [dependency]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if dependency not in state:
                visit(dependency)
        stack.pop()
        state[name] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name)


def test_the_engine_depends_on_nothing_above_it():
    for path in (ROOT / "piloc" / "sim").glob("*.py"):
        above = {m for m in _module_level_imports(path)
                 if not m.startswith(("piloc.sim", "piloc.validation")) and m != "piloc"}
        assert not above, f"{path.name} imports {sorted(above)}"


def test_the_code_has_no_unused_or_undefined_names_and_sorted_imports():
    """``ruff check`` with pyproject.toml's rules (F, I) over every Python folder of the repository."""
    import shutil
    import subprocess

    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is in the dev extras: pip install -e '.[dev]'"
    folders = ["piloc", "plugins", "configs", "tests", "scripts", "examples", "docs"]
    result = subprocess.run([ruff, "check", *folders], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
