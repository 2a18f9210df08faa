"""Griffe extension: a blank line above every Google-style section of a docstring.

Google style separates sections with a blank line, and griffe skips a
section header without one above it (``Returns:`` straight after the last
``Args:`` line renders as plain text). piloc's docstrings often run
sections together; this inserts the blank line before griffe parses them,
so they render as sections. It changes only what the site shows, never the
code. Warnings about a later section may then name a line a little below
the real one.
"""

from __future__ import annotations

import re

import griffe

# Not "Raises:": several of piloc's are prose ("ValueError naming the key") rather than
# "ValueError: naming the key", which griffe would reject; they stay text.
SECTION = re.compile(
    r"^\s*(Args|Arguments|Parameters|Params|Other Parameters|Returns|Return|Yields|Receives|Warns|"
    r"Attributes|Examples?)\s*:\s*$"
)


class BlankLineAboveSections(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        docstring = obj.docstring
        if docstring is None:
            return
        lines: list[str] = []
        for line in docstring.value.split("\n"):
            if lines and lines[-1].strip() and SECTION.match(line):
                lines.append("")
            lines.append(line)
        docstring.value = "\n".join(lines)
