"""``python -m piloc.cli``: the same as the ``piloc`` command."""

from piloc.cli import main

raise SystemExit(main())
