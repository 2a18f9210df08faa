"""The plugins that ship with piloc, installed as the ``piloc_plugins`` package.

Each module registers through the ``piloc`` entry-point group, the same way a
third-party plugin does (see ``pyproject.toml``), so the built-ins exercise
the public plugin path.
"""
