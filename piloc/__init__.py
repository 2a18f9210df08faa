"""piloc: batched PILOC search-and-rescue worlds, plugins, trainer and evaluator."""

import os as _os

# Taichi otherwise asks the network for a newer version every time it starts.
_os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

__version__ = "0.1.0"
