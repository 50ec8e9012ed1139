"""Every Python example of README.md and docs/ runs, and prints what its page shows.

The rules (a ```text block after an example is its output; ``<!-- example: skip REASON -->`` and
``<!-- example: continued -->``) are in :mod:`markdown_examples`. Each example runs in a fresh
namespace (after the blocks it continues) with a temporary folder as its working directory, so
whatever it writes goes there.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from markdown_examples import PAGES, ROOT, Example, examples, matches

ALL = [example for page in PAGES for example in examples(page)]


def _run(example: Example) -> None:
    namespace: dict[str, object] = {"__name__": "__main__"}
    for code in [*example.setup, example.code]:
        exec(compile(code, example.name, "exec"), namespace)


@pytest.mark.parametrize("example", ALL, ids=lambda e: e.name)
def test_example_prints_what_its_page_shows(
    example: Example, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    if example.expected is None:
        pytest.skip(example.skip_reason)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [example.name])
    _run(example)
    printed = capfd.readouterr().out
    assert matches(example.expected, printed), (
        f"{example.name} printed\n{printed}\nwhile its page shows\n{example.expected}"
    )


def test_the_pages_have_examples_that_run() -> None:
    """The collector finds the README's quick start, and runs more examples than it skips."""
    names = [e.name for e in ALL]
    assert any(name.startswith("README.md:") for name in names)
    running = [e for e in ALL if e.expected is not None]
    assert len(running) > len(ALL) - len(running)
    assert all(e.page.is_relative_to(ROOT) for e in ALL)
