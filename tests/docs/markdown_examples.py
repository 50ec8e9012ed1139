"""The code examples of the Markdown pages (README.md and docs/), found and compared.

Every ```` ```python ```` block of a page is an example and runs in the test suite. What it
prints is compared with the ```` ```text ```` block that follows it directly (only blank lines
between); an example with no such block must print nothing. In the expected output ``...``
matches any text, as with doctest's ELLIPSIS. A block is told apart by an HTML comment on the
line before it (invisible on GitHub and on the site):

- ``<!-- example: skip REASON -->``: the block does not run here (it needs an extra, it runs
  for minutes, it is an excerpt); the reason is required, and a skipped block shows no output;
- ``<!-- example: continued -->``: the block runs after the page's previous example, in the
  same namespace (a recipe split into steps).

The rules are checked as the pages are read: a malformed page fails the suite as an example
with a wrong output does.
"""

from __future__ import annotations

import doctest
import re
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: The pages whose examples run: the README and every page of the docs site.
PAGES: tuple[Path, ...] = (ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")))

_FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?P<info>[^`]*)$")
_DIRECTIVE = re.compile(r"^\s*<!--\s*example:\s*(?P<kind>\w+)\s*(?P<text>.*?)\s*-->\s*$")
PYTHON = {"python", "py", "python3"}
OUTPUT = {"text"}


class PageError(ValueError):
    """A page breaks the rules of its examples (see the module docstring)."""


@dataclass(frozen=True)
class Block:
    """A fenced block: its language, its body (the fence's indentation removed), the lines
    (1-based) of its opening and closing fences, and the directive before it."""

    language: str
    body: str
    start: int
    end: int
    directive: tuple[str, str] | None


@dataclass
class Example:
    """A Python block of a page, what it should print (``None``: the block is skipped), and the
    earlier blocks it continues (run first, in the same namespace)."""

    page: Path
    line: int
    code: str
    expected: str | None
    skip_reason: str | None = None
    setup: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        """``page:line``, the page relative to the repository."""
        return f"{self.page.relative_to(ROOT).as_posix()}:{self.line}"


def blocks(text: str) -> list[Block]:
    """The fenced blocks of a Markdown text, in order."""
    lines = text.splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        opening = _FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        indent, fence = opening["indent"], opening["fence"]
        language = opening["info"].split()[0].lower() if opening["info"].strip() else ""
        body: list[str] = []
        j = i + 1
        while j < len(lines):
            closing = _FENCE.match(lines[j])
            if closing and closing["fence"].startswith(fence[0] * len(fence)) and not closing["info"].strip():
                break
            body.append(lines[j][len(indent) :] if lines[j].startswith(indent) else lines[j].lstrip())
            j += 1
        else:
            raise PageError(f"line {i + 1}: a code fence is never closed")
        found.append(Block(language, "\n".join(body), i + 1, j + 1, _directive(lines, i)))
        i = j + 1
    return found


def _directive(lines: list[str], fence_index: int) -> tuple[str, str] | None:
    """The ``<!-- example: KIND TEXT -->`` comment on the nearest non-blank line before a fence."""
    k = fence_index - 1
    while k >= 0 and not lines[k].strip():
        k -= 1
    match = _DIRECTIVE.match(lines[k]) if k >= 0 else None
    return (match["kind"], match["text"]) if match else None


def examples(page: Path) -> list[Example]:
    """The examples of one page, with their expected output; raises :class:`PageError` where the
    page breaks the rules."""
    text = page.read_text(encoding="utf-8")
    lines = text.splitlines()
    try:
        found = blocks(text)
    except PageError as err:
        raise PageError(f"{page}: {err}") from None
    result: list[Example] = []
    previous: Example | None = None
    for index, block in enumerate(found):
        where = f"{page.relative_to(ROOT).as_posix()}:{block.start}"
        if block.language not in PYTHON:
            if block.directive is not None:
                raise PageError(f"{where}: an example directive stands before a {block.language!r} block")
            continue
        follower = found[index + 1] if index + 1 < len(found) else None
        shown = (
            follower
            if follower and follower.language in OUTPUT and _adjacent(lines, block, follower)
            else None
        )
        kind, text = block.directive or ("run", "")
        if kind == "skip":
            if not text:
                raise PageError(f"{where}: 'example: skip' needs a reason")
            if shown is not None:
                raise PageError(f"{where}: a skipped example shows output that nothing checks")
            result.append(Example(page, block.start, block.body, None, skip_reason=text))
            continue
        if kind not in {"run", "continued"}:
            raise PageError(f"{where}: unknown example directive {kind!r} (skip or continued)")
        setup: list[str] = []
        if kind == "continued":
            if previous is None or previous.expected is None:
                raise PageError(f"{where}: 'example: continued' follows no example that runs")
            setup = [*previous.setup, previous.code]
        example = Example(page, block.start, block.body, shown.body if shown else "", setup=setup)
        result.append(example)
        previous = example
    return result


def _adjacent(lines: list[str], block: Block, follower: Block) -> bool:
    """Whether only blank lines stand between two blocks of a page's ``lines``."""
    return all(not line.strip() for line in lines[block.end : follower.start - 1])


def normalized(text: str) -> str:
    """Output as compared: trailing spaces of each line and trailing blank lines removed."""
    return "\n".join(line.rstrip() for line in text.strip("\n").splitlines())


def matches(expected: str, printed: str) -> bool:
    """Whether ``printed`` is the ``expected`` output, ``...`` matching any text."""
    want, got = normalized(expected), normalized(printed)
    if "..." not in want:
        return want == got
    return doctest.OutputChecker().check_output(want + "\n", got + "\n", doctest.ELLIPSIS)
