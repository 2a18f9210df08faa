"""MkDocs hook: turn the Sphinx roles in piloc's docstrings into cross-references.

The docstrings say :class:`~piloc.contract.api.CommStrategy` (Sphinx style);
Markdown renders that as ``:class:<code>~piloc.contract.api.CommStrategy</code>``.
This rewrites it into an optional autorefs reference: a link where the
object is documented on the site, plain code where it is not, and never a
warning. A leading ``~`` shows only the last part of the name, as in Sphinx.
"""

from __future__ import annotations

import re

# The role's leading colon may be gone where griffe split "type: description" at it.
ROLE = re.compile(
    r"(?::|(?<=>))(?:class|func|meth|mod|data|attr|exc|obj):<code>(?P<short>~?)(?P<name>[\w.]+)(?P<call>\(\))?</code>"
)


def _reference(match: re.Match) -> str:
    name = match["name"]
    title = (name.rsplit(".", 1)[-1] if match["short"] else name) + (match["call"] or "")
    return f'<autoref identifier="{name}" optional><code>{title}</code></autoref>'


def on_page_content(html: str, **kwargs) -> str:
    return ROLE.sub(_reference, html)
