"""Our docstrings as the API reference renders them (a griffe extension, see mkdocs.yml).

The docstrings are written for ``help()`` and for the site at once: Markdown tables and
headings, reStructuredText's ``double backticks`` (a Markdown code span too) and Sphinx roles
such as ``:class:`~tracking_env.config.Config```. Before mkdocstrings renders a docstring this
extension turns each role into a code span (``~`` keeps the last name, as Sphinx does), each
run of doctest lines (``>>>`` and its output) into a fenced ``pycon`` block, which Markdown would
otherwise read as prose, brackets as links, and a literal block's ``::`` into ``:`` (the block
itself is indented, which Markdown reads as code).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(
    r":(?:py:)?(?:class|func|meth|mod|attr|data|obj|exc|const|paramref):`(?P<tilde>~?)(?P<target>[^`]+)`"
)
_FENCE = re.compile(r"^\s*(```|~~~)")


def _role(match: re.Match[str]) -> str:
    target = match["target"].strip()
    return f"`{target.rsplit('.', 1)[-1] if match['tilde'] else target}`"


def markdown_docstring(text: str) -> str:
    """``text`` with Sphinx roles as code spans and doctest runs fenced as ``pycon``."""
    lines = _ROLE.sub(_role, text).splitlines()
    out: list[str] = []
    fenced = False
    i = 0
    while i < len(lines):
        line = lines[i]
        if _FENCE.match(line):
            fenced = not fenced
        if not fenced and line.lstrip().startswith(">>>"):
            indent = line[: len(line) - len(line.lstrip())]
            out.append(f"{indent}```pycon")
            while i < len(lines) and lines[i].strip():
                out.append(lines[i])
                i += 1
            out.append(f"{indent}```")
            continue
        if not fenced and line.rstrip().endswith("::"):
            line = line.rstrip()[:-1]  # reStructuredText's literal-block marker; the block is indented
        out.append(line)
        i += 1
    return "\n".join(out)


class MarkdownDocstrings(griffe.Extension):
    """Rewrites every docstring griffe loads with :func:`markdown_docstring`."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_docstring(obj.docstring.value)
