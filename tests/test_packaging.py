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
